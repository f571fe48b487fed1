"""QoS profiles of the contract (DESIGN.md section 4)."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# /radar/sites and /bias/estimates: late joiners get the last message
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# plot streams: reliable, deep enough to absorb a burst of sectors
PLOTS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def plots_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots"


def corrected_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots_corrected"
