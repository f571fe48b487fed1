"""demo_talker: publishes a RadarSiteArray (latched) and PlotBatch messages of one radar.

A smoke test of the contract messages over DDS. Parameters: ``n_plots`` per batch,
``n_batches`` (0 = forever), ``period_s``, ``seed`` (arrays are reproducible from it).
"""
import numpy as np
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor, IntegerRange, FloatingPointRange

from radar_bias.model.types import RadarSite
from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.ros.runtime import spin_node
from radar_bias_msgs.msg import PlotBatch, RadarSite as RadarSiteMsg, RadarSiteArray

DEMO_SITE = RadarSite("demo", 48.72, 2.38, 120.0, 50.0, np.radians(0.06), 4.0, True)


def demo_plots(n: int, seed: int, batch: int) -> dict:
    """Deterministic plot arrays for batch ``batch`` (every 7th altitude NaN)."""
    rng = np.random.default_rng([seed, batch])
    alt = rng.uniform(0.0, 12000.0, n)
    alt[::7] = np.nan
    return {"time_s": 1.7e9 + batch * 4.0 + np.sort(rng.uniform(0, 4.0, n)),
            "range_m": rng.uniform(1e3, 4e5, n), "azimuth_rad": rng.uniform(0, 2 * np.pi, n),
            "altitude_m": alt, "target_address": rng.integers(1, 2**24, n).astype(np.uint32),
            "track_number": np.arange(n, dtype=np.uint32)}


class DemoTalker(Node):
    def __init__(self):
        super().__init__("demo_talker")
        self.declare_parameter("n_plots", 500, ParameterDescriptor(
            description="plots per PlotBatch", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=100000, step=1)]))
        self.declare_parameter("n_batches", 5, ParameterDescriptor(
            description="batches to publish, 0 = forever", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=1000000, step=1)]))
        self.declare_parameter("period_s", 0.5, ParameterDescriptor(
            description="seconds between batches", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=60.0, step=0.0)]))
        self.declare_parameter("seed", 0, ParameterDescriptor(description="array seed", read_only=True))
        p = {n: self.get_parameter(n).value for n in ("n_plots", "n_batches", "period_s", "seed")}
        self.params = p
        self.sites_pub = self.create_publisher(RadarSiteArray, "/radar/sites", qos.LATCHED)
        self.plots_pub = self.create_publisher(PlotBatch, qos.plots_topic(DEMO_SITE.radar_id), qos.PLOTS)
        sites = convert.fill_sites_msg(RadarSiteArray(), RadarSiteMsg, [DEMO_SITE])
        sites.header.stamp = self.get_clock().now().to_msg()
        self.sites_pub.publish(sites)
        self.sent = 0
        self.timer = self.create_timer(p["period_s"], self.tick)

    def tick(self):
        if self.plots_pub.get_subscription_count() == 0 and self.sent == 0:
            return  # nobody listening yet: a volatile topic would drop the batch
        if self.params["n_batches"] and self.sent >= self.params["n_batches"]:
            # linger one period after the last batch so that reliable delivery completes
            self.done = self.sent > self.params["n_batches"]
            self.sent += 1
            return
        cols = demo_plots(self.params["n_plots"], self.params["seed"], self.sent)
        self.plots_pub.publish(convert.fill_plot_batch(PlotBatch(), DEMO_SITE.radar_id, cols))
        self.get_logger().info(f"published batch {self.sent} ({len(cols['time_s'])} plots)")
        self.sent += 1


def main(args=None):
    return spin_node(DemoTalker, args)


if __name__ == "__main__":
    raise SystemExit(main())
