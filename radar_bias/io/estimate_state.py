"""Stable published estimates and the estimator's state file.

``EstimateState`` holds the estimate of every radar that the estimator node publishes. A
new result replaces a radar's estimate only when the new one is ``valid`` (an invalid
result, e.g. a radar that saw no common traffic in the window, never overwrites a good
estimate); radars never estimated validly are published with ``valid`` false.
``merge`` returns the changes (radar, old, new) so that the node can log them.

State file: JSON ``{"method": ..., "saved_unix_s": ..., "estimates": [RadarBias.to_dict()],
"updated_unix_s": {radar_id: wall time the estimate was accepted}, "epochs": {radar_id:
data time of the radar's last confirmed bias change}}`` of the valid estimates (the last two
keys may be absent in files of older versions), written atomically (temporary file + rename) so that a crash
during the write leaves the previous file intact; ``load`` restores it on restart and
ignores (with the reason) a file that is missing, unreadable or malformed.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

from radar_bias.io.atomic import write_json
from radar_bias.model.types import BIAS_PARAMETERS, RadarBias


class EstimateState:
    def __init__(self, radar_ids=()):
        self.method = ""
        self.current: dict[str, RadarBias] = {}
        self.radar_ids = list(radar_ids)
        self.updated_unix_s: dict[str, float] = {}    # when each estimate was accepted
        self.epochs: dict[str, float] = {}            # monitoring: last confirmed change per radar

    def set_radars(self, radar_ids):
        self.radar_ids = list(radar_ids)

    def merge(self, method: str, biases) -> list:
        """Take the valid estimates of a new result; returns [(radar_id, old, new)]."""
        changes = []
        for b in biases:
            if not b.valid or not np.all(np.isfinite(b.vector())):
                continue
            old = self.current.get(b.radar_id)
            self.current[b.radar_id] = b
            self.updated_unix_s[b.radar_id] = time.time()
            changes.append((b.radar_id, old, b))
        if changes:
            self.method = method
        return changes

    def published(self) -> list[RadarBias]:
        """One estimate per known radar (sites order, then any others): the last valid one,
        or an invalid zero estimate."""
        ids = list(self.radar_ids) + [r for r in self.current if r not in self.radar_ids]
        return [self.current.get(r, RadarBias(r, valid=False)) for r in ids]

    def save(self, path: str) -> None:
        doc = {"method": self.method, "saved_unix_s": time.time(),
               "estimates": [b.to_dict() for b in self.current.values()],
               "updated_unix_s": {r: self.updated_unix_s[r] for r in self.current if r in self.updated_unix_s},
               "epochs": dict(self.epochs)}
        write_json(path, doc, indent=1)

    def load(self, path: str) -> str | None:
        """Restore from ``path``; returns None on success, else why nothing was restored."""
        if not os.path.isfile(path):
            return f"no state file {path}"
        try:
            with open(path) as fh:
                doc = json.load(fh)
            biases = [RadarBias.from_dict(d) for d in doc["estimates"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return f"state file {path} unreadable: {exc}"
        self.current = {b.radar_id: b for b in biases if b.valid}
        self.method = str(doc.get("method", ""))
        saved = float(doc.get("saved_unix_s", 0.0) or 0.0)
        updated = doc.get("updated_unix_s") or {}
        self.updated_unix_s = {r: float(updated.get(r, saved)) for r in self.current}
        self.epochs = {str(r): float(v) for r, v in (doc.get("epochs") or {}).items()}
        return None

    def newest_update_unix_s(self) -> float:
        """Wall time of the most recent accepted estimate (0 if none)."""
        return max(self.updated_unix_s.values(), default=0.0)


def describe_change(radar_id: str, old: RadarBias | None, new: RadarBias) -> str:
    """One log line: the parameters that moved, old -> new (angles in degrees)."""
    def fmt(p, v):
        return f"{np.degrees(v):.5f} deg" if p == "azimuth_offset_rad" else f"{v:.6g}"
    parts = []
    for p in BIAS_PARAMETERS:
        nv = getattr(new, p)
        if old is None:
            parts.append(f"{p}={fmt(p, nv)}")
        elif getattr(old, p) != nv:
            parts.append(f"{p} {fmt(p, getattr(old, p))} -> {fmt(p, nv)}")
    head = "first valid estimate" if old is None else "estimate changed"
    return f"{radar_id}: {head}: " + (", ".join(parts) if parts else "unchanged")
