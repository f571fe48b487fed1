"""Where the live pipeline's final estimate departs from ``radar-bias estimate`` (issue 14).

Takes a recording of ``radar-bias pipeline --replay BAG --record REC`` (accumulating
parametric estimator, the default) and the ``radar-bias estimate BAG --method parametric
--json OFFLINE`` document of the same bag, and replays offline what the estimator node
took: its journal (``REC.logs/estimator-state.json.journal``: every /tracks/smoothed and
/tracks/aircraft message, in the order taken). Reports, each as max over radars and
parameters of |x - y| / sigma_offline (sigma_offline: the offline fit's own standard
deviation, from its covariance):

* ``live``: the recorded final /bias/estimates against the offline estimate;
* ``batch_on_live_rows``: the batch parametric fit on every row the estimator took, with
  the last aircraft map's labels, against the offline estimate: what the live chain
  (association, tracker, their labels at the end) changes on its own;
* ``accumulator_on_live_rows``: a ``StreamAccumulator`` fed the same messages in the same
  order, one ``step`` per ``--piece-s`` of data (each value of the list), ``finish`` at the
  end, against the offline estimate, the batch fit on the same rows, and the live one: what
  the accumulation (per-aircraft linearisation points, closing, the aircraft test against
  the current estimate) adds, and how much it depends on the step cadence (the node steps
  once per ``period_data_s`` of data or ``period_s`` of wall clock, whichever comes first).

Usage: scripts/run python bench/bench_live_agreement.py BAG REC OFFLINE.json
[--piece-s 300 1800]. Prints one JSON document. Offline only (no DDS); the journal is
deserialized with rclpy.serialization.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# the estimator node's journal record kinds (nodes/estimator.py, JOURNAL_*)
JOURNAL_SMOOTHED, JOURNAL_AIRCRAFT, JOURNAL_RENAMES = 1, 2, 3


def journal_events(path):
    """[("map", tracks, labels) | ("rows", radar_ids, radar_index, columns)], the frame,
    and the number of rename records (a restarted node's; not replayed here)."""
    from rclpy.serialization import deserialize_message

    from radar_bias.io.journal import MessageJournal
    from radar_bias.model.geodesy import LocalFrame
    from radar_bias.ros import convert
    from radar_bias_msgs.msg import TrackAircraft, TrackSmoothed
    events, frame, renames = [], None, 0
    for kind, payload in MessageJournal(str(path)).records():
        if kind == JOURNAL_AIRCRAFT:
            m = deserialize_message(payload, TrackAircraft)
            events.append(("map", np.frombuffer(m.track_id, np.int64).copy(),
                           np.frombuffer(m.aircraft_id, np.int64).copy()))
        elif kind == JOURNAL_SMOOTHED:
            m = deserialize_message(payload, TrackSmoothed)
            if frame is None:
                frame = LocalFrame(m.frame_latitude_rad, m.frame_longitude_rad, m.frame_height_m)
            cols = convert.read_arrays(m, convert.TRACK_SMOOTHED_FIELDS)
            events.append(("rows", list(m.radar_ids), cols["radar_index"], cols))
        elif kind == JOURNAL_RENAMES:
            renames += 1
    return events, frame, renames


def worst(values, reference, sigma, sites, parameters):
    """max |values - reference| / sigma and where (radar, parameter); the full table."""
    z = np.abs(values - reference) / sigma
    i, j = np.unravel_index(int(np.nanargmax(z)), z.shape)
    return {"max": float(z[i, j]), "at": f"{sites[i].radar_id} {parameters[j]}",
            "per_radar": {s.radar_id: [round(float(v), 3) for v in z[k]] for k, s in enumerate(sites)}}


def accumulate(sites, frame, events, piece_s):
    """The accumulator over the journal's messages, a step per ``piece_s`` of data."""
    from radar_bias.estimators import make_estimator
    from radar_bias.estimators.live.accumulate import StreamAccumulator
    acc = StreamAccumulator(sites, frame, make_estimator("parametric"))
    last, steps = None, 0
    for e in events:
        if e[0] == "map":
            acc.aircraft.update(e[1], e[2])
            continue
        acc.add(e[1], e[2], e[3])
        last = acc.window.newest if last is None else last
        if acc.window.newest - last >= piece_s:
            acc.step()
            last, steps = acc.window.newest, steps + 1
    result = acc.finish()
    return acc, result, steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("record")
    ap.add_argument("offline", help="radar-bias estimate --method parametric --json document")
    ap.add_argument("--piece-s", type=float, nargs="+", default=[300.0, 1800.0])
    a = ap.parse_args()
    from radar_bias.commands.pipeline import final_estimates
    from radar_bias.estimators import EstimatorInput, make_estimator
    from radar_bias.estimators.live.window import EstimateWindow
    from radar_bias.model.types import BIAS_PARAMETERS
    from radar_bias.sim.scenario_bag import read_scenario_bag

    sites = read_scenario_bag(a.bag, truth=False).sites
    off = json.loads(Path(a.offline).read_text())
    by_id = {e["radar_id"]: e for e in off["estimates"]}
    off_v = np.array([[by_id[s.radar_id][p] for p in BIAS_PARAMETERS] for s in sites])
    off_s = np.array([np.sqrt(np.maximum(np.diag(np.reshape(by_id[s.radar_id]["covariance"], (4, 4))), 0.0))
                      for s in sites])
    off_s = np.where(off_s > 0, off_s, np.nan)
    _, live = final_estimates(a.record)
    live_by_id = {b.radar_id: b for b in live}
    live_v = np.array([live_by_id[s.radar_id].vector() for s in sites])

    events, frame, renames = journal_events(Path(str(a.record) + ".logs") / "estimator-state.json.journal")
    out = {"bag": a.bag, "record": a.record, "journal_maps": sum(e[0] == "map" for e in events),
           "journal_row_messages": sum(e[0] == "rows" for e in events),
           "journal_rows": int(sum(len(e[3]["time_s"]) for e in events if e[0] == "rows")),
           "journal_renames": renames,
           "live": worst(live_v, off_v, off_s, sites, BIAS_PARAMETERS)}

    window = EstimateWindow(sites, frame, window_s=np.inf)
    for e in events:
        if e[0] == "map":
            window.aircraft.update(e[1], e[2])
        else:
            window.add(e[1], e[2], e[3])
    data = window.estimator_input()
    t0 = time.perf_counter()
    batch = make_estimator("parametric").estimate(EstimatorInput(sites, data.plots, data.aircraft_id, frame=frame))
    batch_v = np.array([b.vector() for b in batch.biases])
    out["batch_on_live_rows"] = dict(worst(batch_v, off_v, off_s, sites, BIAS_PARAMETERS),
                                     aircraft_used=batch.info["aircraft_used"],
                                     aircraft_rejected=batch.info["aircraft_rejected"],
                                     seconds=time.perf_counter() - t0)
    out["accumulator_on_live_rows"] = []
    for piece in a.piece_s:
        t0 = time.perf_counter()
        acc, result, steps = accumulate(sites, frame, events, piece)
        v = np.array([b.vector() for b in result.biases])
        out["accumulator_on_live_rows"].append({
            "piece_s": piece, "steps": steps, "accumulated_aircraft": acc.closed,
            "rejected_aircraft": acc.rejected, "fits": acc.fits, "seconds": time.perf_counter() - t0,
            "vs_offline": worst(v, off_v, off_s, sites, BIAS_PARAMETERS),
            "vs_batch_on_live_rows": worst(v, batch_v, off_s, sites, BIAS_PARAMETERS),
            "vs_live": worst(v, live_v, off_s, sites, BIAS_PARAMETERS)})
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
