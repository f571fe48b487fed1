# Plots of one radar, one message per sector or scan; arrays of equal length.
std_msgs/Header header     # stamp: time of the newest plot; frame_id: radar_id
string radar_id
float64[] time_s           # plot time as reported, seconds since the UNIX epoch (UTC)
float64[] range_m          # measured slant range
float64[] azimuth_rad      # measured azimuth, clockwise from true north, [0, 2*pi)
float64[] altitude_m       # reported height above the ellipsoid; NaN where none
uint32[] target_address    # 24-bit Mode S address; 0 where unknown
uint32[] track_number      # the radar's own track number; 0 where none
