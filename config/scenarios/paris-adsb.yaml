# Real traffic: three hours of cleaned ADS-B trajectories around Paris (OpenSky Network,
# 2021-10-07 12:00-15:00 UTC; see data/adsb/README.md) seen by three simulated
# radars around Paris, one of them primary, with known constant biases.
name: paris-adsb
start_time_s: null          # start of the recording
duration_s: null            # to its end
centre: {latitude_deg: 48.86, longitude_deg: 2.35}
sectors_per_scan: 8
seed: 11
traffic:
  adsb:
    path: ../../data/adsb/paris-2021-10-07.json.gz   # relative to this file
    max_gap_s: 20
    min_segment_s: 60
    step_s: 1.0
    max_altitude_jump_m: 300
radars:
  - radar_id: PAR_N
    latitude_deg: 49.35
    longitude_deg: 2.45
    height_m: 160
    scan_period_s: 4.0
    start_azimuth_deg: 30
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.055
    bias: {range_offset_m: 90.0, range_gain: 2.5e-4, azimuth_offset_deg: 0.10, time_offset_s: 0.20}
  - radar_id: PAR_SW
    latitude_deg: 48.45
    longitude_deg: 1.70
    height_m: 210
    scan_period_s: 8.0
    start_azimuth_deg: 150
    max_range_m: 260000
    min_elevation_deg: 0.0
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -140.0, range_gain: -4.0e-4, azimuth_offset_deg: -0.14, time_offset_s: -0.30}
  - radar_id: PAR_E_PSR
    latitude_deg: 48.80
    longitude_deg: 3.40
    height_m: 140
    scan_period_s: 5.0
    start_azimuth_deg: 270
    max_range_m: 200000
    min_elevation_deg: 0.0
    detection_probability: 0.90
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 4.0
    bias: {range_offset_m: 170.0, range_gain: 1.5e-4, azimuth_offset_deg: 0.18, time_offset_s: 0.10}
