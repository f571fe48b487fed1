# Network scale (issue 12): twelve radars on a grid over central France, two of them
# primary (no altitude, no address, clutter), scan periods 4-12 s, under an hour of dense
# synthetic en-route traffic (950 aircraft entering over the hour in a 450-km disc,
# about 430 airborne at a time): about 1.2 million plots. The offline scale target
# (radar-bias estimate on this hour: <= 30 s, <= 1 GB; bench/bench_estimate_scale.py)
# and the tracking chain's purity on many overlapping radars are measured on it.
# Biases within the EUROCONTROL limits. Reported altitude: height above the ellipsoid.
name: network12
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 3600
centre: {latitude_deg: 46.8, longitude_deg: 2.5}
sectors_per_scan: 8
seed: 51
traffic:
  synthetic:
    n_aircraft: 950
    radius_m: 450000
    n_airways: 14
    airway_fraction: 0.65
    speed_min_m_s: 120
    speed_max_m_s: 260
    climb_fraction: 0.3
radars:
  - radar_id: N_W
    latitude_deg: 48.30
    longitude_deg: 0.40
    height_m: 120
    scan_period_s: 4.0
    start_azimuth_deg: 0
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 55.0, range_gain: 2.0e-04, azimuth_offset_deg: 0.05, time_offset_s: 0.04}
  - radar_id: N_C
    latitude_deg: 48.45
    longitude_deg: 2.60
    height_m: 95
    scan_period_s: 8.0
    start_azimuth_deg: 45
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 55
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -70.0, range_gain: -3.0e-04, azimuth_offset_deg: -0.07, time_offset_s: -0.06}
  - radar_id: N_E
    latitude_deg: 48.25
    longitude_deg: 4.85
    height_m: 310
    scan_period_s: 10.0
    start_azimuth_deg: 90
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: 80.0, range_gain: 4.0e-04, azimuth_offset_deg: 0.08, time_offset_s: 0.07}
  - radar_id: MN_W_PSR
    latitude_deg: 47.30
    longitude_deg: 0.10
    height_m: 140
    scan_period_s: 6.0
    start_azimuth_deg: 135
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: -85.0, range_gain: 1.5e-04, azimuth_offset_deg: 0.09, time_offset_s: -0.05}
  - radar_id: MN_C
    latitude_deg: 47.25
    longitude_deg: 2.45
    height_m: 210
    scan_period_s: 12.0
    start_azimuth_deg: 180
    max_range_m: 260000
    detection_probability: 0.94
    range_sigma_m: 70
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: 35.0, range_gain: -1.5e-04, azimuth_offset_deg: -0.04, time_offset_s: 0.03}
  - radar_id: MN_E
    latitude_deg: 47.35
    longitude_deg: 5.00
    height_m: 420
    scan_period_s: 5.0
    start_azimuth_deg: 225
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -45.0, range_gain: 2.5e-04, azimuth_offset_deg: 0.06, time_offset_s: -0.02}
  - radar_id: MS_W
    latitude_deg: 46.30
    longitude_deg: 0.50
    height_m: 180
    scan_period_s: 8.0
    start_azimuth_deg: 270
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 50
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 70.0, range_gain: -2.0e-04, azimuth_offset_deg: -0.08, time_offset_s: 0.05}
  - radar_id: MS_C_PSR
    latitude_deg: 46.35
    longitude_deg: 2.75
    height_m: 350
    scan_period_s: 4.0
    start_azimuth_deg: 315
    max_range_m: 160000
    detection_probability: 0.91
    range_sigma_m: 30
    azimuth_sigma_deg: 0.07
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 60.0, range_gain: -1.0e-04, azimuth_offset_deg: -0.06, time_offset_s: 0.02}
  - radar_id: MS_E
    latitude_deg: 46.25
    longitude_deg: 4.80
    height_m: 520
    scan_period_s: 6.0
    start_azimuth_deg: 20
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -60.0, range_gain: 3.5e-04, azimuth_offset_deg: 0.03, time_offset_s: -0.08}
  - radar_id: S_W
    latitude_deg: 45.30
    longitude_deg: 0.20
    height_m: 150
    scan_period_s: 10.0
    start_azimuth_deg: 70
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.075
    bias: {range_offset_m: 90.0, range_gain: 1.0e-04, azimuth_offset_deg: 0.07, time_offset_s: 0.06}
  - radar_id: S_C
    latitude_deg: 45.20
    longitude_deg: 2.50
    height_m: 820
    scan_period_s: 4.0
    start_azimuth_deg: 160
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.055
    bias: {range_offset_m: -30.0, range_gain: -4.5e-04, azimuth_offset_deg: -0.09, time_offset_s: -0.04}
  - radar_id: S_E
    latitude_deg: 45.40
    longitude_deg: 4.90
    height_m: 380
    scan_period_s: 12.0
    start_azimuth_deg: 250
    max_range_m: 260000
    detection_probability: 0.94
    range_sigma_m: 70
    azimuth_sigma_deg: 0.085
    bias: {range_offset_m: 50.0, range_gain: 3.0e-04, azimuth_offset_deg: 0.05, time_offset_s: 0.01}
