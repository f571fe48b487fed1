"""Test-only stand-in for a ``radar-bias pipeline --record`` output: the same topics
(/bias/estimates at a few times, /radar/<id>/plots_corrected) written with rosbags from
the offline chain. Used to test the report without the live pipeline; never by the demo."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer

from radar_bias.io import bag as bagio
from radar_bias.evaluation import evaluation as ev


def write_fake_record(bag_path, out_path, method="least-squares", updates=3, est_params=None):
    """Estimates from the plots seen up to ``updates`` evenly spaced times; each raw plot
    batch corrected with the latest valid estimate of its radar. Returns the final biases."""
    bag = bagio.read_bag(bag_path)
    store = bagio.typestore()
    t_min, t_max = float(bag.plots.time_s.min()), float(bag.plots.time_s.max())
    times = t_min + (t_max - t_min) * np.arange(1, updates + 1) / updates
    history = []
    for tc in times:
        keep = bag.plots.time_s <= tc
        run = ev.run_offline(bag.sites, bag.plots.select(keep), method, est_params)
        history.append((float(tc), run.result.biases))
    messages = []
    for tc, biases in history:
        messages.append((tc, 0, ev.ESTIMATES_TOPIC, bagio.BIAS_ARRAY,
                         bagio.serialize(bagio.biases_to_msg(biases, method, tc, store),
                                         bagio.BIAS_ARRAY, store)))
    latest = {}
    k = 0
    for topic, msgtype, ts, raw in bagio.iter_raw(bag_path):
        if not (topic.startswith("/radar/") and topic.endswith("/plots")):
            continue
        msg = store.deserialize_cdr(raw, msgtype)
        stamp = ts * 1e-9
        while k < len(history) and history[k][0] <= stamp:
            for b in history[k][1]:
                if b.valid:
                    latest[b.radar_id] = b
            k += 1
        a = bagio.msg_to_arrays(msg)
        b = latest.get(msg.radar_id)
        r, az, t = (a["range_m"], a["azimuth_rad"], a["time_s"]) if b is None else \
            b.correct(a["range_m"], a["azimuth_rad"], a["time_s"])
        out = bagio.plot_batch_msg(msg.radar_id, t, r, az, a["altitude_m"], a["target_address"],
                                   a["track_number"], stamp, store)
        messages.append((stamp, 1, f"/radar/{msg.radar_id}/plots_corrected", bagio.PLOT_BATCH,
                         bagio.serialize(out, bagio.PLOT_BATCH, store)))
    messages.sort(key=lambda m: (m[0], m[1]))
    writer = Writer(Path(out_path), version=9)
    writer.open()
    try:
        conns = {}
        for _, _, topic, msgtype, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for stamp, _, topic, _, raw in messages:
            writer.write(conns[topic], int(round(stamp * 1e9)), raw)
    finally:
        writer.close()
    return history[-1][1]
