# Estimated systematic errors of one radar.
# Model: z_r = (1 + range_gain) r + range_offset_m, z_az = az + azimuth_offset_rad,
#        t_reported = t + time_offset_s.
string radar_id
bool valid                 # false while not observable from the data seen
float64 range_offset_m
float64 range_gain
float64 azimuth_offset_rad
float64 time_offset_s
float64[16] covariance     # row-major 4x4 over (range_offset_m, range_gain,
                           # azimuth_offset_rad, time_offset_s); zeros where not estimated
uint32 plots_used
