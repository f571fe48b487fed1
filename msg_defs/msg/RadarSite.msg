# One surveillance radar: where it is and how precise it is nominally.
string radar_id            # [A-Za-z0-9_]+, unique
float64 latitude_deg       # WGS-84 antenna position
float64 longitude_deg
float64 height_m           # antenna height above the WGS-84 ellipsoid
float64 range_sigma_m      # nominal random error, 1 sigma
float64 azimuth_sigma_rad
float64 scan_period_s
bool reports_altitude      # false for a primary radar
