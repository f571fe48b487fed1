"""asterix_in and asterix_out in one process (rclpy, DDS on loopback; UDP only to
127.0.0.1, a bounded number of datagrams): good datagrams become batches, bad ones are
counted by reason on /diagnostics and lose no good record; a corrected batch goes out as
its records with only I040 and I140 rewritten; a bad parameter value is rejected."""
from __future__ import annotations

import socket
import time

import numpy as np
import yaml

from ros_helpers import require_ros

require_ros()

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from radar_bias.io.asterix import blocks as B  # noqa: E402
from radar_bias.io.asterix import cat034, cat048  # noqa: E402
from radar_bias.io.asterix.errors import Rejects  # noqa: E402
from radar_bias.ros import qos  # noqa: E402
from radar_bias_msgs.msg import AsterixRecords, PlotBatch, RadarSiteArray  # noqa: E402
from test_nodes_inprocess import Harness  # noqa: E402

SITES = {"sites": [{"sac": 7, "sic": 3, "radar_id": "R1", "latitude_deg": 47.0, "longitude_deg": 2.0,
                    "height_m": 100.0, "scan_period_s": 4.0}]}


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _feed(n_scans=3, scan=4.0, sectors=8):
    """One radar: 5 plots per sector, a CAT034 sector crossing after each sector."""
    out = []
    t0 = 8 * 3600.0
    for k in range(n_scans * sectors):
        t = t0 + k * scan / sectors + np.linspace(0.05, scan / sectors - 0.05, 5)
        theta = np.round((t - t0) / scan % 1.0 * 65536).astype(np.int64) % 65536
        rec, lens = cat048.encode(7, 3, np.round(t * 128).astype(np.int64), np.full(5, 5000 + 100 * k), theta, 5,
                                  fl_raw=(np.full(5, 1400), np.ones(5, bool)),
                                  address=(np.arange(1, 6) + 100, np.ones(5, bool)))
        out.append(B.write_block(48, rec))
        crec, _ = cat034.encode(7, 3, 2, [round((t0 + (k + 1) * scan / sectors) * 128)])
        out.append(B.write_block(34, crec))
    return out


def test_asterix_in_counts_bad_datagrams_and_asterix_out_resends_corrected(ros, tmp_path):
    from radar_bias.nodes.asterix_in import AsterixIn
    from radar_bias.nodes.asterix_out import AsterixOut
    sites = tmp_path / "sites.yaml"
    sites.write_text(yaml.safe_dump(SITES))
    in_port, out_port = _free_port(), _free_port()
    ain = AsterixIn(parameter_overrides=[Parameter("group", value="127.0.0.1"), Parameter("port", value=in_port),
                                         Parameter("sites_file", value=str(sites)),
                                         Parameter("date", value="2024-05-14"),
                                         Parameter("flush_after_s", value=0.5)])
    aout = AsterixOut(parameter_overrides=[Parameter("destination", value="127.0.0.1"),
                                           Parameter("port", value=out_port),
                                           Parameter("radar_ids", value=["R1"])])
    h = Harness(ain, aout)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", out_port))
    rx.setblocking(False)
    try:
        h.listen(PlotBatch, qos.plots_topic("R1"), qos.STREAM)
        h.listen(AsterixRecords, "/asterix/R1/records", qos.STREAM)
        h.listen(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        assert h.spin_until(lambda: h.got[qos.SITES_TOPIC], 10.0)
        good = _feed()
        bad = [good[0][:-3],                              # truncated: length overruns the datagram
               bytes([99, 0, 4, 0]),                      # unknown category
               B.write_block(48, b"\xff\xff\xff"),       # FSPEC without an end
               good[2]]                                  # a duplicated packet
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in good[:2] + bad + good[2:]:
                tx.sendto(d, ("127.0.0.1", in_port))
                time.sleep(0.002)
        n_plots = 5 * len(good) // 2
        assert h.spin_until(lambda: sum(len(m.time_s) for m in h.got[qos.plots_topic("R1")]) >= n_plots, 20.0)
        batches = h.got[qos.plots_topic("R1")]
        assert sum(len(m.time_s) for m in batches) == n_plots        # no good record lost
        assert len(batches) == len(good) // 2                        # one batch per sector (CAT034)
        rej = ain.decoder.rejects
        assert dict(rej) == {"truncated_block": 1, "unknown_category": 1, "fspec_without_end": 1,
                             "duplicate_datagram": 1}
        ain.diag.publish()
        status = ain._status()
        assert status[2]["rejected_duplicate_datagram"] == 1 and status[2]["rejected_truncated_block"] == 1
        ain.diag.publish()
        # a corrected batch: the records come back with the new rho, theta, time only
        first, recs = batches[0], h.got["/asterix/R1/records"][0]
        corrected = PlotBatch()
        corrected.header = first.header
        corrected.radar_id = "R1"
        corrected.time_s = np.asarray(first.time_s) - 0.5
        corrected.range_m = np.asarray(first.range_m) - 100.0
        corrected.azimuth_rad = np.asarray(first.azimuth_rad)
        corrected.altitude_m = np.asarray(first.altitude_m)
        corrected.target_address = np.asarray(first.target_address, np.uint32)
        corrected.track_number = np.asarray(first.track_number, np.uint32)
        pub = h.node.create_publisher(PlotBatch, qos.corrected_topic("R1"), qos.STREAM)
        got = []

        def received():
            try:
                got.append(rx.recv(65535))
            except BlockingIOError:
                pass
            return got

        h.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
        pub.publish(corrected)
        assert h.spin_until(received, 10.0)
        data = b"".join(got)
        buf = B.padded(data)
        blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
        r = cat048.decode(buf, blocks.select(blocks.category == 48))
        orig = bytes(recs.records)
        _, _, r0 = _decode(orig)
        np.testing.assert_array_equal(r.tod_raw, r0.tod_raw - 64)
        np.testing.assert_array_equal(r.rho_raw, np.round((r0.rho_raw / 256 * 1852 - 100) / 1852 * 256))
        np.testing.assert_array_equal(r.address, r0.address)
        assert (blocks.category == 34).sum() == 1                      # the sector crossing after them
        # a bad run-time value is rejected with the reason, the old one stays
        res = ain.set_parameters([Parameter("sectors_per_scan", value=0)])[0]
        assert not res.successful and ain.decoder.config.sectors_per_scan == 8
    finally:
        rx.close()
        h.close()


def _decode(records):
    data = B.write_block(48, records)
    buf = B.padded(data)
    blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
    return buf, blocks, cat048.decode(buf, blocks)
