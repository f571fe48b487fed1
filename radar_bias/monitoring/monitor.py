"""The estimator node's monitor: safety gate, change detectors and limits of every radar.

``NetworkMonitor`` is what stands between the estimator's results and what the node
publishes:

* ``review(biases)``: the candidates of a run; a radar whose change detector suspects a
  change (not yet confirmed) is held (its last valid estimate stays: the corrector follows
  a new bias only once the change is confirmed); the others go through the
  ``EstimateGuard`` with the detectors' epochs, so that after a confirmed change the radar's
  estimate may jump to the new bias. Returns the accepted estimates.
* ``add_block(biases, t0, t1)``: the estimates of one block of data (change.py); returns
  the change events. On a confirmed change the caller re-estimates the radar from the data
  after ``event.change_time_s`` (the estimator node drops the radar's rows before it).
* ``statuses(radar_ids)``: one ``status.RadarStatus`` per radar.

The epoch of a radar is the data time at which its last change was confirmed (0 before
any): a value that only grows over a stream, also across restarts of the node, which is
what the corrector compares (``/bias/changes``).
"""
from __future__ import annotations

from radar_bias.model.types import RadarBias
from radar_bias.monitoring.change import ChangeConfig, ChangeDetector, ChangeEvent
from radar_bias.monitoring.gate import EstimateGuard, GateConfig, SafetyGate
from radar_bias.monitoring.limits import LimitsConfig
from radar_bias.monitoring.status import RadarStatus, radar_status


class NetworkMonitor:
    def __init__(self, gate: GateConfig | None = None, limits: LimitsConfig | None = None,
                 change: ChangeConfig | None = None):
        self.guard = EstimateGuard(SafetyGate(gate or GateConfig()))
        self.limits = (limits or LimitsConfig()).validate()
        self.change_config = (change or ChangeConfig()).validate()
        self.detectors: dict[str, ChangeDetector] = {}
        self.checks: dict[str, dict] = {}
        self.held: dict[str, int] = {}
        self.anomalous_blocks: list = []       # (t0, t1, radars) left out of the detectors

    def configure(self, gate: GateConfig, limits: LimitsConfig, change: ChangeConfig) -> None:
        """New settings at run time (the state of every radar is kept)."""
        self.guard.gate = SafetyGate(gate)
        self.limits = limits.validate()
        self.change_config = change.validate()
        for d in self.detectors.values():
            d.config = self.change_config

    def detector(self, radar_id: str) -> ChangeDetector:
        d = self.detectors.get(radar_id)
        if d is None:
            d = self.detectors[radar_id] = ChangeDetector(radar_id, self.change_config)
        return d

    def epochs(self) -> dict:
        return {r: (d.last_change.detected_at_s if d.last_change is not None else 0.0)
                for r, d in self.detectors.items()}

    def review(self, biases, checks: dict | None = None) -> list[RadarBias]:
        if checks is not None:
            self.checks.update(checks)
        candidates = []
        for b in biases:
            if self.detector(b.radar_id).state == "suspected":
                self.held[b.radar_id] = self.held.get(b.radar_id, 0) + 1
                continue
            candidates.append(b)
        return self.guard.review(candidates, self.epochs())

    def add_block(self, biases, t0: float, t1: float) -> list[ChangeEvent]:
        """Feed one block's estimates to the detectors; a block where several radars deviate
        strongly at once is an estimation failure and is left out (change.py)."""
        cfg = self.change_config
        deviating = [b.radar_id for b in biases if self.detector(b.radar_id).deviation(b) > cfg.anomaly_sigma]
        if len(deviating) >= cfg.anomaly_radars:
            self.anomalous_blocks.append((t0, t1, deviating))
            return []
        events = []
        for b in biases:
            e = self.detector(b.radar_id).add(b, t0, t1)
            if e is not None:
                events.append(e)
        return events

    def applied(self, radar_id: str) -> RadarBias | None:
        st = self.guard.state.get(radar_id)
        return None if st is None else st.last_valid

    def statuses(self, radar_ids) -> list[RadarStatus]:
        out = []
        for rid in radar_ids:
            st = self.guard.state.get(rid)
            out.append(radar_status(rid, self.applied(rid), self.limits, st, self.detectors.get(rid),
                                    self.checks.get(rid)))
        return out
