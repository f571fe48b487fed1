# Spatially varying biases (for the nonparametric method): the four radars of
# default.yaml, but each radar's range and azimuth bias is the constant part plus a
# low-order Fourier series in azimuth and a smooth function of range (terms in
# (r / reference_range_m)^j), and two radars drift slowly in time.
#   d_range(r, az) = sum_k [a_k cos(k az) + b_k sin(k az)] + sum_j c_j (r / r_ref)^j
#   d_az(r, az)    = same form (coefficients given in degrees via the *_deg keys)
name: field
start_time_utc: "2024-05-14T08:00:00Z"
duration_s: 3600
centre: {latitude_deg: 47.0, longitude_deg: 2.5}
sectors_per_scan: 8
seed: 3
traffic:
  synthetic:
    n_aircraft: 150
    radius_m: 320000
    n_airways: 9
    airway_fraction: 0.6
radars:
  - radar_id: NORTH
    latitude_deg: 47.95
    longitude_deg: 2.30
    height_m: 180
    scan_period_s: 4.0
    max_range_m: 250000
    range_sigma_m: 40
    azimuth_sigma_deg: 0.055
    detection_probability: 0.97
    bias:
      range_offset_m: 120.0
      range_gain: 0.0
      azimuth_offset_deg: 0.12
      time_offset_s: 0.30
      field:
        range_fourier_m: [[40.0, -25.0], [15.0, 10.0]]
        azimuth_fourier_deg: [[0.04, 0.03], [-0.02, 0.015]]
        range_poly_m: [0.0, 30.0]          # + 30 m (r / r_ref)^2
        azimuth_poly_deg: []
        reference_range_m: 250000
      drift: {range_rate_m_per_s: 0.0, range_amplitude_m: 20.0, azimuth_amplitude_deg: 0.01, period_s: 7200}
  - radar_id: EAST
    latitude_deg: 47.10
    longitude_deg: 3.95
    height_m: 320
    scan_period_s: 8.0
    start_azimuth_deg: 90
    max_range_m: 260000
    range_sigma_m: 55
    azimuth_sigma_deg: 0.07
    detection_probability: 0.95
    bias:
      range_offset_m: -80.0
      azimuth_offset_deg: -0.15
      time_offset_s: -0.20
      field:
        range_fourier_m: [[-30.0, 20.0]]
        azimuth_fourier_deg: [[0.03, -0.05], [0.0, 0.02], [0.01, 0.0]]
        range_poly_m: [-20.0, 40.0]
        azimuth_poly_deg: [0.02]
        reference_range_m: 260000
  - radar_id: SOUTH
    latitude_deg: 46.15
    longitude_deg: 2.05
    height_m: 450
    scan_period_s: 12.0
    start_azimuth_deg: 200
    max_range_m: 280000
    range_sigma_m: 70
    azimuth_sigma_deg: 0.08
    detection_probability: 0.93
    bias:
      range_offset_m: 200.0
      azimuth_offset_deg: 0.05
      time_offset_s: 0.50
      drift: {range_rate_m_per_s: 0.01, azimuth_rate_deg_per_s: 0.0}
  - radar_id: WEST_PSR
    latitude_deg: 47.05
    longitude_deg: 1.15
    height_m: 120
    scan_period_s: 6.0
    start_azimuth_deg: 300
    max_range_m: 200000
    range_sigma_m: 30
    azimuth_sigma_deg: 0.06
    detection_probability: 0.90
    reports_altitude: false
    clutter_per_scan: 5.0
    bias:
      range_offset_m: -150.0
      azimuth_offset_deg: 0.20
      time_offset_s: -0.40
      field:
        range_fourier_m: [[25.0, 25.0], [0.0, -15.0]]
        azimuth_fourier_deg: [[-0.05, 0.0]]
        reference_range_m: 200000
