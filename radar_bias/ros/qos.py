"""QoS profiles of the contract (docs/design.md section 4)."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# /radar/sites and /bias/estimates: late joiners get the last message
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# plot streams: reliable, deep enough to absorb a burst of sectors
PLOTS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
# /diagnostics: transient local, so a reader that matches late (a recorder, a monitoring
# tool) still gets each node's latest statuses; plain volatile readers match it too
DIAGNOSTICS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def plots_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots"


def corrected_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots_corrected"


def resent_topic(radar_id: str) -> str:
    """Internal side topic of /radar/<id>/plots: the source's recent batches sent again to a
    joining association (ros.resend.PlotResender)."""
    return f"/radar/{radar_id}/plots_resent"

# internal streams of the live pipeline (and the plot subscriptions of its nodes): reliable
# KEEP_ALL, so that a busy subscriber applies back-pressure instead of losing samples
STREAM = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_ALL,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
# end-of-stream markers (/pipeline/end): one per stage, late joiners get them all
END_MARKERS = QoSProfile(depth=20, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

TRACK_PLOTS_TOPIC = "/tracks/plots"
TRACK_AIRCRAFT_TOPIC = "/tracks/aircraft"
TRACK_SMOOTHED_TOPIC = "/tracks/smoothed"
# the tracker's renames after an association restart (TrackAircraft, latched: track_id = the
# restarted association's ids, aircraft_id = the ids they continue; tracking.dedup)
TRACK_RENAMES_TOPIC = "/tracks/renames"
# association shards (tracking.shards): plots a shard tracked but does not own, and its maps
TRACK_PLOTS_BORDER_TOPIC = "/tracks/plots_border"


def shard_aircraft_topic(index: int) -> str:
    return f"/tracks/aircraft_shard{int(index)}"

ESTIMATES_TOPIC = "/bias/estimates"
SITES_TOPIC = "/radar/sites"
END_TOPIC = "/pipeline/end"
# the estimator's confirmed bias changes (std_msgs/String JSON, latched; monitoring.monitor)
CHANGES_TOPIC = "/bias/changes"
# topics published with LATCHED (depth 1): a late reader gets the newest sample only
LATCHED_TOPICS = (SITES_TOPIC, ESTIMATES_TOPIC, "/bias/truth", CHANGES_TOPIC)
PROGRESS_TOPIC = "/pipeline/progress"
