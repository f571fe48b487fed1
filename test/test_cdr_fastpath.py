"""The per-message fast paths on serialized PlotBatch bytes (io.cdr fixed layout,
corrector min/max validity test and in-place rewrite, association.on_plots) give what
the message objects give: corrupt, truncated and unequal-length batches are rejected with
the right counters and the node goes on; good batches come out byte-identical to
``serialize_message`` of the corrected message (every field byte; the serializer leaves
alignment padding uncleared, so padding is not compared)."""
from __future__ import annotations


import numpy as np
import pytest

from ros_helpers import require_ros

require_ros()

from rclpy.serialization import serialize_message  # noqa: E402

from radar_bias.io.cdr import PlotBatchView  # noqa: E402
from radar_bias.model.types import RadarBias, RadarSite  # noqa: E402
from radar_bias.ros import qos  # noqa: E402
from radar_bias.ros import convert
from radar_bias_msgs.msg import PlotBatch, RadarSite as RadarSiteMsg, RadarSiteArray  # noqa: E402

SITE = RadarSite("T1", 47.0, 2.5, 100.0, 40.0, float(np.radians(0.06)), 4.0, True)
COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number")


def _cols(n, seed, t0=100.0):
    rng = np.random.default_rng(seed)
    return {"time_s": t0 + np.sort(rng.uniform(0, 4, n)), "range_m": rng.uniform(1e3, 2e5, n),
            "azimuth_rad": rng.uniform(0, 2 * np.pi, n),
            "altitude_m": np.where(rng.uniform(size=n) < 0.5, np.nan, rng.uniform(0, 1e4, n)),
            "target_address": rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32),
            "track_number": rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)}


def _msg(radar_id, cols, frame_id=None):
    msg = convert.fill_plot_batch(PlotBatch(), radar_id, cols)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 5678
    msg.header.frame_id = radar_id if frame_id is None else frame_id
    return msg


def test_view_matches_the_fields_and_rejects_every_truncation():
    for n in (0, 1, 2, 5, 33):
        for rid, frame in (("T", ""), ("T1", "frame"), ("NORTH_LONG", "abc")):
            cols = _cols(n, n)
            raw = serialize_message(_msg(rid, cols, frame))
            view = PlotBatchView(raw)
            assert (view.n, view.radar_id, view.frame_id, view.sec, view.nanosec) == (n, rid, frame, 1234, 5678)
            f, u = view.floats(), view.uints()
            for k, c in enumerate(COLUMNS):
                got = view.column(c)
                np.testing.assert_array_equal(got, cols[c])
                np.testing.assert_array_equal(f[k] if k < 4 else u[k - 4], cols[c])
            end = view.offsets["track_number"] + 4 * n       # the last byte the layout needs
            assert end <= len(raw)
            for cut in range(len(raw)):          # every prefix short of it: ValueError
                if cut < end:
                    with pytest.raises(ValueError):
                        PlotBatchView(raw[:cut])
                else:
                    assert PlotBatchView(raw[:cut]).n == n
    msg = _msg("T1", _cols(4, 0))
    msg.range_m = convert._to_array(np.arange(2.0), "d")
    view = PlotBatchView(serialize_message(msg))
    assert view.n is None and not view.equal_lengths()
    assert view.lengths == {"time_s": 4, "range_m": 2, "azimuth_rad": 4, "altitude_m": 4,
                            "target_address": 4, "track_number": 4}
    with pytest.raises(ValueError):
        view.floats()


def _fields(raw):
    """The bytes of every field of a PlotBatch, padding left out: rclpy's serializer does
    not clear alignment padding, so two serializations of one message may differ there."""
    import struct
    raw = bytes(raw)
    out, pos = [raw[:12]], 12
    for _ in range(2):                                    # frame_id, radar_id
        pos += -pos % 4
        (n,) = struct.unpack_from("<I", raw, pos)
        out.append(raw[pos:pos + 4 + n])
        pos += 4 + n
    for size in (8, 8, 8, 8, 4, 4):
        pos += -pos % 4
        (n,) = struct.unpack_from("<I", raw, pos)
        out.append(raw[pos:pos + 4])
        pos += 4
        if n:
            pos += -(pos - 4) % size
        out.append(raw[pos:pos + n * size])
        pos += n * size
    return out


def _corrector(bias):
    from radar_bias.nodes.corrector import Corrector
    node = Corrector()
    node.on_sites(convert.fill_sites_msg(RadarSiteArray(), RadarSiteMsg, [SITE]))
    if bias is not None:
        node.biases["T1"] = bias
    out = []
    node.pubs["T1"].publish = out.append
    return node, out


def _reference(cols, bias, keep=None):
    """serialize_message of the corrected message (the reference of the fast path)."""
    cols = {k: v if keep is None else v[keep] for k, v in cols.items()}
    if bias is not None:
        cols["range_m"], cols["azimuth_rad"], cols["time_s"] = bias.correct(
            cols["range_m"], cols["azimuth_rad"], cols["time_s"])
    return serialize_message(_msg("T1", cols))


@pytest.mark.parametrize("with_bias", [True, False])
def test_corrector_rejects_bad_bytes_and_corrects_byte_identically(ros, with_bias):
    bias = RadarBias("T1", range_offset_m=80.0, range_gain=2e-4,
                     azimuth_offset_rad=float(np.radians(0.1)), time_offset_s=0.2) if with_bias else None
    node, out = _corrector(bias)
    topic = qos.plots_topic("T1")
    try:
        good = [_cols(n, seed=n) for n in (1, 5, 7, 40)]
        good[1]["azimuth_rad"][0] = 0.0                   # bounds are inclusive / exclusive
        good[1]["range_m"][1] = node.p["max_range_m"]
        good[1]["altitude_m"][:] = np.nan                 # no altitudes at all
        for cols in good:
            node.on_plots(serialize_message(_msg("T1", cols)), "T1", topic)
            assert _fields(out[-1]) == _fields(_reference(cols, bias))
        n_out = len(out)
        raw = serialize_message(_msg("T1", good[2]))
        node.on_plots(raw[:len(raw) // 2], "T1", topic)            # truncated
        node.on_plots(b"\x00\x00" + raw[2:], "T1", topic)          # big-endian flag
        node.on_plots(b"garbage", "T1", topic)
        unequal = _msg("T1", good[2])
        unequal.altitude_m = convert._to_array(np.zeros(9), "d")
        node.on_plots(serialize_message(unequal), "T1", topic)
        node.on_plots(serialize_message(_msg("T2", good[2])), "T1", topic)
        assert len(out) == n_out
        assert node.rejected["malformed"] == 3 and node.rejected["unequal_lengths"] == 9
        assert node.rejected["radar_id_mismatch"] == 7
        # bad plots: left out and counted by reason, the rest corrected
        cols = _cols(8, seed=3)
        cols["range_m"][[1, 2]] = [np.nan, -1.0]
        cols["azimuth_rad"][3] = 2 * np.pi
        cols["time_s"][4] = np.nan
        cols["altitude_m"][5] = 30000.5
        cols["altitude_m"][6] = -np.inf
        node.on_plots(serialize_message(_msg("T1", cols)), "T1", topic)
        keep = np.ones(8, bool)
        keep[1:7] = False
        assert _fields(out[-1]) == _fields(_reference(cols, bias, keep))
        r = node.rejected
        assert (r["nonfinite_time"], r["nonfinite_range"], r["negative_range"], r["nonfinite_azimuth"],
                r["azimuth_out_of_range"], r["altitude_out_of_range"]) == (1, 1, 1, 0, 1, 2)
        node.on_plots(serialize_message(_msg("T1", good[0])), "T1", topic)   # still running
        assert _fields(out[-1]) == _fields(_reference(good[0], bias)) and len(out) == n_out + 2
        empty = serialize_message(_msg("T1", _cols(0, 0)))
        node.on_plots(empty, "T1", topic)
        assert out[-1] == empty
    finally:
        node.destroy_node()


def test_association_rejects_bad_bytes_and_queues_the_columns(ros):
    from rclpy.parameter import Parameter
    from radar_bias.nodes.association import Association
    node = Association(parameter_overrides=[Parameter("resend_wait_s", value=0.0)])   # no catch-up hold
    try:
        node.on_sites(convert.fill_sites_msg(RadarSiteArray(), RadarSiteMsg, [SITE]))
        node.process = lambda flush=False: None
        topic = qos.plots_topic("T1")
        a, b = _cols(5, 1, t0=100.0), _cols(3, 2, t0=110.0)
        raw = serialize_message(_msg("T1", a))
        node.on_plots(raw, topic)
        node.on_plots(raw[:-3], topic)                             # truncated
        node.on_plots(b"\x00\x01\x00", topic)
        unequal = _msg("T1", b)
        unequal.track_number = convert._to_array(np.zeros(6, np.uint32), "I")
        node.on_plots(serialize_message(unequal), topic)
        node.on_plots(serialize_message(_msg("T9", b)), topic)
        node.on_plots(raw, topic)                                  # duplicate
        node.on_plots(serialize_message(_msg("T1", b)), topic)
        c = node.intake.counts
        assert node.diag.counters["malformed_batches"] == 2 and node.diag.counters["batches"] == 7
        assert (c["unequal_lengths"], c["unknown_radar"], c["duplicate_batch"]) == (6, 3, 5)
        parts = node.buffer._parts
        assert len(parts) == 2
        for (radar, got), want in zip(parts, (a, b)):
            assert radar == 0
            for k in COLUMNS:
                assert got[k].dtype == want[k].dtype
                np.testing.assert_array_equal(got[k], want[k])
    finally:
        node.destroy_node()


def test_encode_plot_batch_equals_the_serialised_message():
    """encode_plot_batch gives the bytes rosbags' serialiser gives, for every alignment of
    the strings and array lengths (empty arrays included), and PlotBatchView reads them."""
    from radar_bias.io import bag as bagio
    from radar_bias.io.cdr import PlotBatchView, encode_plot_batch
    store = bagio.typestore()
    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 3, 5, 17):
        for rid in ("A", "AB", "ABC", "NORTH_PSR", "X1234567"):
            for fid in ("", rid, "xy"):
                cols = [rng.uniform(1.7e9, 1.8e9, n)] + [rng.normal(size=n) for _ in range(3)]
                u = [rng.integers(0, 2 ** 24, n).astype(np.uint32), rng.integers(0, 9, n).astype(np.uint32)]
                msg = bagio.plot_batch_msg(rid, *cols, *u, stamp_s=1.7e9 + 0.123456789, store=store)
                msg.header.frame_id = fid
                ref = bagio.serialize(msg, bagio.PLOT_BATCH, store)
                got = encode_plot_batch(rid, msg.header.stamp.sec, msg.header.stamp.nanosec, fid,
                                        np.array(cols).reshape(4, n), np.array(u).reshape(2, n))
                assert got == ref, (n, rid, fid)
                view = PlotBatchView(got)
                assert view.radar_id == rid and view.n == n
                assert np.array_equal(view.floats(), np.array(cols).reshape(4, n))
