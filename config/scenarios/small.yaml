# Small scenario for tests: 3 overlapping radars (one primary), crossing synthetic
# traffic, 15 minutes; simulates in well under 5 s.
name: small
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 900
centre: {latitude_deg: 47.0, longitude_deg: 2.5}
sectors_per_scan: 8
seed: 7
traffic:
  synthetic:
    n_aircraft: 40
    radius_m: 160000
    n_airways: 5
    airway_fraction: 0.5
radars:
  - radar_id: A
    latitude_deg: 47.40
    longitude_deg: 2.50
    height_m: 150
    scan_period_s: 4.0
    max_range_m: 200000
    range_sigma_m: 40
    azimuth_sigma_deg: 0.06
    detection_probability: 0.95
    bias: {range_offset_m: 100.0, range_gain: 2.0e-4, azimuth_offset_deg: 0.10, time_offset_s: 0.25}
  - radar_id: B
    latitude_deg: 46.75
    longitude_deg: 3.10
    height_m: 250
    scan_period_s: 8.0
    start_azimuth_deg: 120
    max_range_m: 200000
    range_sigma_m: 60
    azimuth_sigma_deg: 0.075
    detection_probability: 0.95
    bias: {range_offset_m: -120.0, range_gain: -3.0e-4, azimuth_offset_deg: -0.12, time_offset_s: -0.15}
  - radar_id: C_PSR
    latitude_deg: 46.80
    longitude_deg: 1.85
    height_m: 100
    scan_period_s: 5.0
    start_azimuth_deg: 240
    max_range_m: 170000
    range_sigma_m: 35
    azimuth_sigma_deg: 0.05
    detection_probability: 0.9
    reports_altitude: false
    clutter_per_scan: 3.0
    bias: {range_offset_m: 60.0, range_gain: 1.0e-4, azimuth_offset_deg: 0.18, time_offset_s: 0.10}
