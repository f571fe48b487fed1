"""demo_listener: prints what arrives on /radar/sites and /radar/<id>/plots.

Parameters: ``radar_id`` to listen to, ``count`` batches before exiting (0 = forever),
``dump`` an .npz path where the received arrays are saved (for tests).
"""
import numpy as np
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor

from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.ros.runtime import spin_node
from radar_bias_msgs.msg import PlotBatch, RadarSiteArray


class DemoListener(Node):
    def __init__(self):
        super().__init__("demo_listener")
        self.declare_parameter("radar_id", "demo", ParameterDescriptor(description="radar to listen to", read_only=True))
        self.declare_parameter("count", 1, ParameterDescriptor(description="batches before exit, 0 = forever", read_only=True))
        self.declare_parameter("dump", "", ParameterDescriptor(description=".npz path for the received arrays", read_only=True))
        radar_id = self.get_parameter("radar_id").value
        self.count = self.get_parameter("count").value
        self.dump = self.get_parameter("dump").value
        self.received = []
        self.sites = None
        self.create_subscription(RadarSiteArray, "/radar/sites", self.on_sites, qos.LATCHED)
        self.create_subscription(PlotBatch, qos.plots_topic(radar_id), self.on_plots, qos.PLOTS)

    def on_sites(self, msg):
        self.sites = convert.sites_from_msg(msg)
        for s in self.sites:
            print(f"site {s.radar_id}: {s.latitude_deg:.5f} N {s.longitude_deg:.5f} E "
                  f"{s.height_m:.1f} m, scan {s.scan_period_s} s, altitude={s.reports_altitude}", flush=True)

    def on_plots(self, msg):
        cols = convert.plot_batch_arrays(msg)
        self.received.append(cols)
        alt = cols["altitude_m"]
        print(f"batch {len(self.received)} from {msg.radar_id}: {len(cols['time_s'])} plots, "
              f"range {cols['range_m'].min():.0f}..{cols['range_m'].max():.0f} m, "
              f"{int(np.isnan(alt).sum())} without altitude", flush=True)
        if self.count and len(self.received) >= self.count:
            if self.dump:
                np.savez(self.dump, **{k: np.concatenate([r[k] for r in self.received])
                                       for k in cols}, n_sites=len(self.sites or []))
            self.done = True


def main(args=None):
    return spin_node(DemoListener, args)


if __name__ == "__main__":
    raise SystemExit(main())
