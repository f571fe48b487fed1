# ARTAS size (issue 14): 48 radars on an 8 x 6 grid about 150 km apart over France and its
# neighbours (1,050 x 750 km), 8 of them primary (no altitude, no address, clutter), scan
# periods 4-12 s, and 4,000 synthetic en-route aircraft entering over the hour in a
# 650-km disc (the density of network12.yaml scaled by 4,000 / 950): about 17 million plots,
# 4,700 a second in real time. Biases within the EUROCONTROL limits. What it is for: whether
# the live pipeline sustains real time at this size, and with how many association shards
# (README, "Nodes on several machines"). Simulating it takes minutes and gigabytes
# (README figures).
name: artas48
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 3600
centre: {latitude_deg: 46.8, longitude_deg: 2.5}
sectors_per_scan: 8
seed: 48
traffic:
  synthetic:
    n_aircraft: 4000
    radius_m: 650000
    n_airways: 30
    airway_fraction: 0.65
    speed_min_m_s: 120
    speed_max_m_s: 260
    climb_fraction: 0.3
radars:
  - radar_id: R00
    latitude_deg: 43.442
    longitude_deg: -4.150
    height_m: 389
    scan_period_s: 12.0
    start_azimuth_deg: 258
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -62.2, range_gain: 2.5e-04, azimuth_offset_deg: 0.028, time_offset_s: -0.001}
  - radar_id: R01
    latitude_deg: 43.344
    longitude_deg: -2.032
    height_m: 600
    scan_period_s: 10.0
    start_azimuth_deg: 79
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 45
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: -76.8, range_gain: -3.5e-04, azimuth_offset_deg: -0.000, time_offset_s: -0.054}
  - radar_id: R02
    latitude_deg: 43.316
    longitude_deg: -0.202
    height_m: 427
    scan_period_s: 6.0
    start_azimuth_deg: 357
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -41.1, range_gain: 1.2e-04, azimuth_offset_deg: 0.078, time_offset_s: 0.011}
  - radar_id: R03_PSR
    latitude_deg: 43.363
    longitude_deg: 1.428
    height_m: 527
    scan_period_s: 12.0
    start_azimuth_deg: 89
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 45
    azimuth_sigma_deg: 0.08
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 53.1, range_gain: 2.8e-04, azimuth_offset_deg: 0.019, time_offset_s: -0.076}
  - radar_id: R04
    latitude_deg: 43.307
    longitude_deg: 3.456
    height_m: 588
    scan_period_s: 10.0
    start_azimuth_deg: 356
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -63.6, range_gain: -1.4e-04, azimuth_offset_deg: 0.006, time_offset_s: -0.029}
  - radar_id: R05
    latitude_deg: 43.407
    longitude_deg: 5.395
    height_m: 512
    scan_period_s: 6.0
    start_azimuth_deg: 214
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 30
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: -5.4, range_gain: 8.4e-05, azimuth_offset_deg: -0.062, time_offset_s: -0.021}
  - radar_id: R06
    latitude_deg: 43.418
    longitude_deg: 7.313
    height_m: 248
    scan_period_s: 5.0
    start_azimuth_deg: 114
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 40
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 78.5, range_gain: 1.2e-04, azimuth_offset_deg: 0.056, time_offset_s: 0.031}
  - radar_id: R07
    latitude_deg: 43.448
    longitude_deg: 9.023
    height_m: 519
    scan_period_s: 8.0
    start_azimuth_deg: 335
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 70
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -82.6, range_gain: -3.2e-04, azimuth_offset_deg: -0.085, time_offset_s: -0.080}
  - radar_id: R10
    latitude_deg: 44.819
    longitude_deg: -4.209
    height_m: 539
    scan_period_s: 4.0
    start_azimuth_deg: 261
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 35
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: 74.2, range_gain: -3.3e-04, azimuth_offset_deg: -0.061, time_offset_s: 0.080}
  - radar_id: R11_PSR
    latitude_deg: 44.648
    longitude_deg: -2.086
    height_m: 282
    scan_period_s: 12.0
    start_azimuth_deg: 124
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 55
    azimuth_sigma_deg: 0.05
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: -18.9, range_gain: 3.1e-05, azimuth_offset_deg: -0.083, time_offset_s: 0.018}
  - radar_id: R12
    latitude_deg: 44.851
    longitude_deg: -0.193
    height_m: 512
    scan_period_s: 8.0
    start_azimuth_deg: 44
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 70
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 65.5, range_gain: -3.0e-04, azimuth_offset_deg: -0.081, time_offset_s: -0.049}
  - radar_id: R13
    latitude_deg: 44.666
    longitude_deg: 1.436
    height_m: 188
    scan_period_s: 10.0
    start_azimuth_deg: 69
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 50
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -55.1, range_gain: -2.9e-04, azimuth_offset_deg: 0.025, time_offset_s: -0.012}
  - radar_id: R14
    latitude_deg: 44.640
    longitude_deg: 3.473
    height_m: 478
    scan_period_s: 4.0
    start_azimuth_deg: 259
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 50
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: 59.5, range_gain: -3.0e-04, azimuth_offset_deg: 0.059, time_offset_s: -0.065}
  - radar_id: R15
    latitude_deg: 44.740
    longitude_deg: 5.458
    height_m: 417
    scan_period_s: 8.0
    start_azimuth_deg: 239
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 50
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -3.6, range_gain: -2.5e-04, azimuth_offset_deg: -0.087, time_offset_s: -0.007}
  - radar_id: R16
    latitude_deg: 44.693
    longitude_deg: 7.168
    height_m: 115
    scan_period_s: 5.0
    start_azimuth_deg: 94
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 35
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 61.9, range_gain: -7.6e-05, azimuth_offset_deg: -0.025, time_offset_s: 0.036}
  - radar_id: R17_PSR
    latitude_deg: 44.911
    longitude_deg: 9.032
    height_m: 430
    scan_period_s: 12.0
    start_azimuth_deg: 281
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 40
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 33.1, range_gain: 2.3e-04, azimuth_offset_deg: -0.081, time_offset_s: 0.075}
  - radar_id: R20
    latitude_deg: 46.161
    longitude_deg: -4.367
    height_m: 134
    scan_period_s: 4.0
    start_azimuth_deg: 115
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 35
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 49.5, range_gain: -2.2e-04, azimuth_offset_deg: -0.072, time_offset_s: -0.008}
  - radar_id: R21
    latitude_deg: 46.191
    longitude_deg: -2.504
    height_m: 189
    scan_period_s: 4.0
    start_azimuth_deg: 345
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -14.6, range_gain: 3.0e-04, azimuth_offset_deg: -0.028, time_offset_s: -0.068}
  - radar_id: R22
    latitude_deg: 46.228
    longitude_deg: -0.522
    height_m: 416
    scan_period_s: 5.0
    start_azimuth_deg: 212
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 55
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 53.7, range_gain: 2.7e-04, azimuth_offset_deg: -0.053, time_offset_s: 0.018}
  - radar_id: R23
    latitude_deg: 46.206
    longitude_deg: 1.526
    height_m: 259
    scan_period_s: 5.0
    start_azimuth_deg: 350
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 60
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: -46.5, range_gain: -2.0e-04, azimuth_offset_deg: 0.088, time_offset_s: -0.003}
  - radar_id: R24
    latitude_deg: 46.166
    longitude_deg: 3.630
    height_m: 342
    scan_period_s: 10.0
    start_azimuth_deg: 234
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 60
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: -35.5, range_gain: 3.9e-04, azimuth_offset_deg: -0.079, time_offset_s: 0.054}
  - radar_id: R25_PSR
    latitude_deg: 46.191
    longitude_deg: 5.545
    height_m: 355
    scan_period_s: 5.0
    start_azimuth_deg: 358
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 55
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 52.0, range_gain: 3.0e-04, azimuth_offset_deg: 0.062, time_offset_s: -0.069}
  - radar_id: R26
    latitude_deg: 45.993
    longitude_deg: 7.373
    height_m: 185
    scan_period_s: 4.0
    start_azimuth_deg: 170
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: 78.7, range_gain: -1.6e-04, azimuth_offset_deg: -0.062, time_offset_s: 0.027}
  - radar_id: R27
    latitude_deg: 46.028
    longitude_deg: 9.237
    height_m: 526
    scan_period_s: 4.0
    start_azimuth_deg: 21
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 30
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: 74.4, range_gain: 3.4e-05, azimuth_offset_deg: 0.018, time_offset_s: 0.072}
  - radar_id: R30
    latitude_deg: 47.510
    longitude_deg: -4.409
    height_m: 434
    scan_period_s: 12.0
    start_azimuth_deg: 190
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 30
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: -11.9, range_gain: 6.9e-05, azimuth_offset_deg: -0.048, time_offset_s: -0.016}
  - radar_id: R31
    latitude_deg: 47.336
    longitude_deg: -2.302
    height_m: 308
    scan_period_s: 6.0
    start_azimuth_deg: 109
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 65.0, range_gain: -3.5e-04, azimuth_offset_deg: -0.000, time_offset_s: 0.038}
  - radar_id: R32
    latitude_deg: 47.333
    longitude_deg: -0.359
    height_m: 252
    scan_period_s: 4.0
    start_azimuth_deg: 90
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 35
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 57.7, range_gain: -3.1e-04, azimuth_offset_deg: -0.049, time_offset_s: 0.074}
  - radar_id: R33_PSR
    latitude_deg: 47.552
    longitude_deg: 1.489
    height_m: 114
    scan_period_s: 4.0
    start_azimuth_deg: 252
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 45
    azimuth_sigma_deg: 0.08
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 4.2, range_gain: -3.2e-04, azimuth_offset_deg: 0.074, time_offset_s: 0.060}
  - radar_id: R34
    latitude_deg: 47.447
    longitude_deg: 3.542
    height_m: 227
    scan_period_s: 4.0
    start_azimuth_deg: 61
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 81.5, range_gain: -3.9e-04, azimuth_offset_deg: -0.010, time_offset_s: 0.040}
  - radar_id: R35
    latitude_deg: 47.520
    longitude_deg: 5.685
    height_m: 338
    scan_period_s: 4.0
    start_azimuth_deg: 235
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 70
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 68.4, range_gain: -2.1e-04, azimuth_offset_deg: -0.041, time_offset_s: 0.069}
  - radar_id: R36
    latitude_deg: 47.611
    longitude_deg: 7.519
    height_m: 530
    scan_period_s: 5.0
    start_azimuth_deg: 3
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 35
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 30.3, range_gain: -3.4e-04, azimuth_offset_deg: 0.016, time_offset_s: 0.008}
  - radar_id: R37
    latitude_deg: 47.436
    longitude_deg: 9.553
    height_m: 130
    scan_period_s: 5.0
    start_azimuth_deg: 81
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 50
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 88.1, range_gain: 3.5e-04, azimuth_offset_deg: -0.013, time_offset_s: 0.057}
  - radar_id: R40
    latitude_deg: 48.949
    longitude_deg: -4.591
    height_m: 91
    scan_period_s: 4.0
    start_azimuth_deg: 297
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: -51.2, range_gain: -1.3e-05, azimuth_offset_deg: -0.054, time_offset_s: -0.076}
  - radar_id: R41_PSR
    latitude_deg: 48.801
    longitude_deg: -2.766
    height_m: 529
    scan_period_s: 5.0
    start_azimuth_deg: 281
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 55
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 87.2, range_gain: 3.7e-04, azimuth_offset_deg: -0.021, time_offset_s: 0.033}
  - radar_id: R42
    latitude_deg: 48.861
    longitude_deg: -0.552
    height_m: 173
    scan_period_s: 12.0
    start_azimuth_deg: 248
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 35
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -35.1, range_gain: 1.4e-04, azimuth_offset_deg: 0.067, time_offset_s: -0.041}
  - radar_id: R43
    latitude_deg: 48.765
    longitude_deg: 1.417
    height_m: 507
    scan_period_s: 10.0
    start_azimuth_deg: 93
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 60
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: 27.9, range_gain: 3.7e-04, azimuth_offset_deg: -0.049, time_offset_s: 0.064}
  - radar_id: R44
    latitude_deg: 48.735
    longitude_deg: 3.435
    height_m: 372
    scan_period_s: 12.0
    start_azimuth_deg: 320
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 56.2, range_gain: 3.1e-04, azimuth_offset_deg: -0.083, time_offset_s: 0.080}
  - radar_id: R45
    latitude_deg: 48.772
    longitude_deg: 5.405
    height_m: 495
    scan_period_s: 5.0
    start_azimuth_deg: 198
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 45
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -27.0, range_gain: -1.4e-04, azimuth_offset_deg: 0.004, time_offset_s: -0.018}
  - radar_id: R46
    latitude_deg: 48.778
    longitude_deg: 7.736
    height_m: 237
    scan_period_s: 12.0
    start_azimuth_deg: 51
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 45
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: -36.2, range_gain: -2.2e-04, azimuth_offset_deg: 0.068, time_offset_s: -0.056}
  - radar_id: R47_PSR
    latitude_deg: 48.913
    longitude_deg: 9.775
    height_m: 309
    scan_period_s: 4.0
    start_azimuth_deg: 26
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: -45.1, range_gain: -2.9e-04, azimuth_offset_deg: 0.018, time_offset_s: -0.007}
  - radar_id: R50
    latitude_deg: 50.051
    longitude_deg: -4.932
    height_m: 323
    scan_period_s: 4.0
    start_azimuth_deg: 18
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: 77.3, range_gain: -2.6e-05, azimuth_offset_deg: 0.058, time_offset_s: 0.079}
  - radar_id: R51
    latitude_deg: 50.095
    longitude_deg: -2.559
    height_m: 396
    scan_period_s: 5.0
    start_azimuth_deg: 133
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 70
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -39.4, range_gain: -3.6e-04, azimuth_offset_deg: -0.003, time_offset_s: 0.044}
  - radar_id: R52
    latitude_deg: 50.145
    longitude_deg: -0.661
    height_m: 242
    scan_period_s: 8.0
    start_azimuth_deg: 288
    max_range_m: 250000
    detection_probability: 0.97
    range_sigma_m: 70
    azimuth_sigma_deg: 0.08
    bias: {range_offset_m: -35.0, range_gain: -5.9e-05, azimuth_offset_deg: -0.077, time_offset_s: -0.031}
  - radar_id: R53
    latitude_deg: 50.034
    longitude_deg: 1.525
    height_m: 305
    scan_period_s: 5.0
    start_azimuth_deg: 276
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 45
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: -89.3, range_gain: 1.5e-04, azimuth_offset_deg: 0.062, time_offset_s: 0.001}
  - radar_id: R54
    latitude_deg: 50.178
    longitude_deg: 3.644
    height_m: 247
    scan_period_s: 8.0
    start_azimuth_deg: 122
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 55
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: 83.2, range_gain: -3.8e-05, azimuth_offset_deg: -0.079, time_offset_s: -0.069}
  - radar_id: R55_PSR
    latitude_deg: 50.224
    longitude_deg: 5.711
    height_m: 525
    scan_period_s: 8.0
    start_azimuth_deg: 70
    max_range_m: 180000
    detection_probability: 0.9
    range_sigma_m: 40
    azimuth_sigma_deg: 0.05
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: 66.7, range_gain: 4.2e-05, azimuth_offset_deg: 0.060, time_offset_s: 0.015}
  - radar_id: R56
    latitude_deg: 50.169
    longitude_deg: 7.625
    height_m: 525
    scan_period_s: 8.0
    start_azimuth_deg: 278
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 50
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: -16.2, range_gain: -3.3e-04, azimuth_offset_deg: 0.075, time_offset_s: 0.021}
  - radar_id: R57
    latitude_deg: 50.065
    longitude_deg: 9.758
    height_m: 242
    scan_period_s: 6.0
    start_azimuth_deg: 177
    max_range_m: 250000
    detection_probability: 0.95
    range_sigma_m: 50
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: 26.2, range_gain: -2.1e-04, azimuth_offset_deg: -0.074, time_offset_s: 0.034}
