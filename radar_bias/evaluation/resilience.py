"""How a pipeline run took its faults (``radar-bias chaos``): what the recording and the
fault log say about the corrected output's continuity, its completeness and the final
estimates.

* ``output_gaps``: the corrected output's pauses. A pause is judged against the input (the
  recorded ``/radar/<id>/plots``, received by the recorder beside the corrector): the time
  the output lagged with input waiting, i.e. for each gap between two corrected messages
  the time from the first input message inside it to the end of the gap (a pause of the
  input itself is no pause of the corrector);
* ``corrector_restarts``: for each kill of the corrector (fault log), the time to the first
  corrected message of the process that replaced it;
* ``completeness``: every input batch (topic, header stamp) matched with its corrected one;
  the batches without one, and which of them arrived while no corrector was live (between a
  kill of the corrector and its next output);
* ``estimate_differences``: the final estimates against a run without faults, in the
  reference's standard deviations.
"""
from __future__ import annotations

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS


def _stamp(msg) -> tuple:
    return int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)


def read_streams(record, radar_ids):
    """{"in": [(t_receive, radar, stamp, n)], "out": [...]} of the recording (receive times
    in seconds of the recorder's clock, the system clock)."""
    from radar_bias.io.bag import iter_raw, typestore
    store = typestore()
    out = {"in": [], "out": []}
    topics = {f"/radar/{r}/plots": ("in", r) for r in radar_ids}
    topics.update({f"/radar/{r}/plots_corrected": ("out", r) for r in radar_ids})
    for topic, mt, ts, raw in iter_raw(record, list(topics)):
        kind, rid = topics[topic]
        m = store.deserialize_cdr(raw, mt)
        out[kind].append((ts * 1e-9, rid, _stamp(m), len(m.time_s)))
    for k in out:
        out[k].sort(key=lambda x: x[0])
    return out


def _first_output_of_restart(t_out, fault):
    """Receive time of the first corrected message of the process that replaced the killed
    one (None if none came). Messages the killed process had sent are still recorded for
    a moment after the kill (a SIGTERM'd node flushes; in-flight samples arrive), so the
    search starts where the fault log saw the new process (``respawn_s``, the supervisor's
    pid file polled by ``radar-bias chaos``), else at the kill."""
    start = max(fault["time_s"], fault.get("respawn_s") or 0.0)
    j = np.searchsorted(t_out, start, side="right")
    return float(t_out[j]) if j < len(t_out) else None


def corrector_restarts(faults, out_times) -> list[dict]:
    """[{"kill_s", "signal", "respawn_s", "first_output_after_s", "restart_s"}] for each
    corrector fault: the time from the kill to the new process's first output."""
    t = np.asarray(out_times, float)
    res = []
    for f in faults:
        if f["node"] != "corrector":
            continue
        nxt = _first_output_of_restart(t, f)
        res.append({"kill_s": f["time_s"], "signal": f["signal"], "respawn_s": f.get("respawn_s"),
                    "first_output_after_s": nxt, "restart_s": None if nxt is None else nxt - f["time_s"]})
    return res


def output_gaps(streams) -> dict:
    """Longest pause of the corrected output overall, and with input waiting (module doc)."""
    t_out = np.array([x[0] for x in streams["out"]])
    t_in = np.array([x[0] for x in streams["in"]])
    if len(t_out) < 2:
        return {"longest_gap_s": None, "longest_gap_with_input_waiting_s": None}
    gaps = np.diff(t_out)
    k = int(np.argmax(gaps))
    lag = np.zeros(len(gaps))
    j = np.searchsorted(t_in, t_out[:-1], side="right")       # first input after each output
    has = j < len(t_in)
    first_in = np.where(has, t_in[np.minimum(j, len(t_in) - 1)], np.inf)
    inside = has & (first_in < t_out[1:])
    lag[inside] = t_out[1:][inside] - first_in[inside]
    kl = int(np.argmax(lag))
    return {"longest_gap_s": float(gaps[k]), "longest_gap_at_s": float(t_out[k]),
            "longest_gap_with_input_waiting_s": float(lag[kl]), "at_s": float(t_out[kl]),
            "median_output_spacing_s": float(np.median(gaps))}


def completeness(streams, faults) -> dict:
    """Input batches with and without their corrected batch; the missing ones that arrived
    while a corrector was live are the failures."""
    from collections import Counter
    out = Counter((r, s) for _, r, s, _ in streams["out"])
    t_out = np.array([x[0] for x in streams["out"]])
    down = []
    for f in faults:
        if f["node"] == "corrector":
            nxt = _first_output_of_restart(t_out, f)
            down.append((f["time_s"], np.inf if nxt is None else nxt))
    missing = []
    plots_in = plots_missing = 0
    for t, r, s, n in streams["in"]:
        plots_in += n
        if out[(r, s)] > 0:
            out[(r, s)] -= 1
            continue
        plots_missing += n
        missing.append((t, r, s, n, any(a - 0.5 <= t <= b for a, b in down)))
    live_missing = [m for m in missing if not m[4]]
    return {"input_batches": len(streams["in"]), "input_plots": plots_in,
            "corrected_batches": len(streams["out"]),
            "missing_batches": len(missing), "missing_plots": plots_missing,
            "missing_while_corrector_down": len(missing) - len(live_missing),
            "missing_while_corrector_live": len(live_missing),
            "missing_live_examples": [(round(t, 3), r, s) for t, r, s, _, _ in live_missing[:5]]}


def estimate_differences(reference, result) -> dict:
    """{radar: {parameter: (result - reference) / sigma_reference}} and the largest |.|."""
    ref = {b.radar_id: b for b in reference}
    out, worst = {}, 0.0
    for b in result:
        a = ref.get(b.radar_id)
        if a is None or not (a.valid and b.valid):
            continue
        sd = np.sqrt(np.clip(np.diag(np.asarray(a.covariance).reshape(4, 4)), 0, None))
        d = {}
        for k, p in enumerate(BIAS_PARAMETERS):
            if sd[k] > 0:
                d[p] = float((getattr(b, p) - getattr(a, p)) / sd[k])
                worst = max(worst, abs(d[p]))
        out[b.radar_id] = d
    return {"sigmas": out, "largest_abs_sigma": worst}


def foreign_traffic(bag, streams) -> dict:
    """{radar: (recorded, in the bag)} where the recording holds more input batches than the
    bag: another publisher on the same ROS domain (empty when the run was alone)."""
    from collections import Counter
    from radar_bias.io.bag import iter_raw
    in_bag = Counter(t.split("/")[2] for t, _, _, _ in iter_raw(bag) if t.startswith("/radar/")
                     and t.endswith("/plots"))
    got = Counter(r for _, r, _, _ in streams["in"])
    return {r: (got[r], in_bag[r]) for r in got if got[r] > in_bag[r]}
