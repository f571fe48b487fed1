# default.yaml with a bias step: EAST's azimuth offset moves by +0.08 deg after 40 minutes
# (antenna work), the case the change detector must catch within 10 minutes
# (bench/bench_monitoring.py; without the step, default.yaml is the no-false-alarm case).
name: bias-step
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 3600
centre: {latitude_deg: 47.0, longitude_deg: 2.5}
sectors_per_scan: 8
seed: 1
traffic:
  synthetic:
    n_aircraft: 150
    radius_m: 320000
    n_airways: 9
    airway_fraction: 0.6
    speed_min_m_s: 120
    speed_max_m_s: 260
    climb_fraction: 0.3
radars:
  - radar_id: NORTH
    latitude_deg: 47.95
    longitude_deg: 2.30
    height_m: 180
    scan_period_s: 4.0
    start_azimuth_deg: 0
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.055
    reports_altitude: true
    bias: {range_offset_m: 120.0, range_gain: 3.0e-4, azimuth_offset_deg: 0.12, time_offset_s: 0.30}
  - radar_id: EAST
    latitude_deg: 47.10
    longitude_deg: 3.95
    height_m: 320
    scan_period_s: 8.0
    start_azimuth_deg: 90
    max_range_m: 260000
    min_elevation_deg: 0.0
    detection_probability: 0.95
    range_sigma_m: 55
    azimuth_sigma_deg: 0.07
    reports_altitude: true
    bias:
      range_offset_m: -80.0
      range_gain: -2.0e-4
      azimuth_offset_deg: -0.15
      time_offset_s: -0.20
      steps: [{at_s: 2400.0, azimuth_offset_deg: 0.08}]
  - radar_id: SOUTH
    latitude_deg: 46.15
    longitude_deg: 2.05
    height_m: 450
    scan_period_s: 12.0
    start_azimuth_deg: 200
    max_range_m: 280000
    min_elevation_deg: 0.0
    detection_probability: 0.93
    range_sigma_m: 70
    azimuth_sigma_deg: 0.08
    reports_altitude: true
    bias: {range_offset_m: 200.0, range_gain: 5.0e-4, azimuth_offset_deg: 0.05, time_offset_s: 0.50}
  - radar_id: WEST_PSR
    latitude_deg: 47.05
    longitude_deg: 1.15
    height_m: 120
    scan_period_s: 6.0
    start_azimuth_deg: 300
    max_range_m: 200000
    min_elevation_deg: 0.0
    detection_probability: 0.90
    range_sigma_m: 30
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: -150.0, range_gain: 1.0e-4, azimuth_offset_deg: 0.20, time_offset_s: -0.40}
