# Plots labelled by the association node with their per-radar track (not part of the
# five contract messages; radar_bias internal topic /tracks/plots). Arrays of equal length.
std_msgs/Header header        # stamp: time of the newest plot
string[] radar_ids            # radar_index refers into this list (the node's site order)
float64 frame_latitude_rad    # ENU frame of east_m/north_m/up_m (LocalFrame origin)
float64 frame_longitude_rad
float64 frame_height_m
uint16[] radar_index
float64[] time_s              # as reported
float64[] range_m
float64[] azimuth_rad
float64[] altitude_m          # NaN where none
uint32[] target_address
uint32[] track_number
int64[] track_id              # the radar's track (globally unique id), tentative or confirmed
float64[] east_m              # filtered position at the plot time
float64[] north_m
float64[] up_m
