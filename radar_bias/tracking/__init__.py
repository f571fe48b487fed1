"""From plots to aircraft: plot intake and reordering, per-radar plot-to-track association,
cross-radar track-to-aircraft association, the EKF and RTS smoothing, the streaming chain
and windows the live nodes use.

May import: radar_bias.model.
"""
