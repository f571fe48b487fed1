# Eight radars (two primary) over two hours of dense synthetic en-route traffic: the size
# of the bag of issue 14 (about 570k plots, 110k batches). Used to check that the live
# pipeline finishes every batch of a long, many-radar bag replayed as fast as possible.
name: eight-radar-2h
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 7200
centre: {latitude_deg: 46.8, longitude_deg: 8.0}
sectors_per_scan: 8
seed: 8
traffic:
  synthetic:
    n_aircraft: 335
    radius_m: 330000
    n_airways: 12
    airway_fraction: 0.6
    speed_min_m_s: 120
    speed_max_m_s: 260
    climb_fraction: 0.3
radars:
  - radar_id: WEISSENSTEIN
    latitude_deg: 48.0613
    longitude_deg: 8.0000
    height_m: 790
    scan_period_s: 4.0
    start_azimuth_deg: 0
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: -104.8, range_gain: 3.5e-05, azimuth_offset_deg: -0.039, time_offset_s: 0.08}
  - radar_id: LAEGERN
    latitude_deg: 47.6918
    longitude_deg: 9.3028
    height_m: 714
    scan_period_s: 4.5
    start_azimuth_deg: 45
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: 32.3, range_gain: 8.4e-05, azimuth_offset_deg: 0.123, time_offset_s: -0.02}
  - radar_id: HOLBERG
    latitude_deg: 46.8000
    longitude_deg: 9.8425
    height_m: 637
    scan_period_s: 5.0
    start_azimuth_deg: 90
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: -106.3, range_gain: 4.0e-04, azimuth_offset_deg: -0.009, time_offset_s: 0.27}
  - radar_id: LA_DOLE
    latitude_deg: 45.9082
    longitude_deg: 9.3028
    height_m: 685
    scan_period_s: 6.0
    start_azimuth_deg: 135
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: -41.1, range_gain: 2.9e-04, azimuth_offset_deg: -0.080, time_offset_s: -0.28}
  - radar_id: MONTE_LEMA
    latitude_deg: 45.5387
    longitude_deg: 8.0000
    height_m: 755
    scan_period_s: 8.0
    start_azimuth_deg: 180
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: -44.0, range_gain: -3.9e-04, azimuth_offset_deg: 0.083, time_offset_s: -0.27}
  - radar_id: ALBIS
    latitude_deg: 45.9082
    longitude_deg: 6.6972
    height_m: 759
    scan_period_s: 4.0
    start_azimuth_deg: 225
    max_range_m: 250000
    min_elevation_deg: 0.0
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.065
    reports_altitude: true
    bias: {range_offset_m: -182.9, range_gain: 2.2e-04, azimuth_offset_deg: 0.097, time_offset_s: -0.18}
  - radar_id: BERN_PSR
    latitude_deg: 46.8000
    longitude_deg: 7.2104
    height_m: 554
    scan_period_s: 6.0
    start_azimuth_deg: 270
    max_range_m: 200000
    min_elevation_deg: 0.0
    detection_probability: 0.9
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 87.5, range_gain: 3.0e-04, azimuth_offset_deg: 0.064, time_offset_s: 0.34}
  - radar_id: GENEVA_PSR
    latitude_deg: 47.1822
    longitude_deg: 7.4416
    height_m: 524
    scan_period_s: 5.0
    start_azimuth_deg: 315
    max_range_m: 200000
    min_elevation_deg: 0.0
    detection_probability: 0.9
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 91.3, range_gain: 6.2e-05, azimuth_offset_deg: 0.139, time_offset_s: -0.29}
