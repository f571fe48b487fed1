"""What happens to bias estimates once they are computed, and how the live pipeline watches
itself. Pure Python on numpy, no rclpy: the nodes and commands are thin adapters over it.

* ``gate``: the safety gate. An estimate outside plausible bounds, or one that moves more
  than k sigma from the last valid estimate without a confirmed change to justify it, is
  not applied; the last valid estimate stays and the decision says why.
* ``limits``: the current bias of each radar against the EUROCONTROL limits.
* ``change``: change detection on estimates of disjoint blocks of data (two-sided CUSUM of
  their normalised differences from the reference of the earlier blocks).
* ``status``: the per-radar status (OK / WARN / ERROR with the values) that /diagnostics
  and the report show.
* ``supervision``: process supervision of the pipeline's nodes (restart with backoff, a
  give-up rule) and the heartbeat watchdog, testable without DDS.
* ``pacing``: flow control of a replay, which runs at most ``max_lead_s`` of data time
  ahead of the slowest stage's reported progress.

May import: radar_bias.model.
"""
