# Cross-radar association of the association node's window (topic /tracks/aircraft,
# reliable, transient local, depth 1): every confirmed track and the aircraft it belongs to.
std_msgs/Header header
int64[] track_id
int64[] aircraft_id           # smallest track id of the aircraft's tracks
