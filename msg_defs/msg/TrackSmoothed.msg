# Smoothed track pieces from the tracker node (topic /tracks/smoothed): one row per plot of a
# confirmed track, final once published. Arrays of equal length; covariance 6 per row.
std_msgs/Header header        # stamp: time of the newest row
string[] radar_ids            # radar_index refers into this list
float64 frame_latitude_rad    # ENU frame of the smoothed positions (LocalFrame origin)
float64 frame_longitude_rad
float64 frame_height_m
uint16[] radar_index
float64[] time_s              # the plot as reported
float64[] range_m
float64[] azimuth_rad
float64[] altitude_m
uint32[] target_address
uint32[] track_number
int64[] track_id
int64[] aircraft_id           # at the time of smoothing; -1 = not yet associated
float64[] east_m              # smoothed position and velocity in the frame
float64[] north_m
float64[] up_m
float64[] east_mps
float64[] north_mps
float64[] up_mps
float64[] position_covariance # per row ee, en, eu, nn, nu, uu (m^2)
float64[] smoothed_range_m    # smoothed position seen from the row's radar (still biased)
float64[] smoothed_azimuth_rad
float64[] smoothed_altitude_m
