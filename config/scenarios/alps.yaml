# Mountain layout (issue 12): four radars on Alpine summits, 1.5-2.3 km above the
# ellipsoid (1.45-2.25 km above sea level), two of them primary (no altitude, no address,
# clutter), over an hour of synthetic traffic: 150 en-route aircraft plus departures and
# arrivals of eight airports in the valleys and plains 1.2-2 km below the antennas, so that
# the traffic near each radar is low, climbing or descending, often below the antenna
# (the radars look down to -3 deg; terrain masking is not modelled).
# Altitude: Mode S pressure altitude on a cold low-pressure day (QNH 1002 hPa, 8 K below
# ISA, geoid 50 m above the ellipsoid): at FL350 the true height is about 350 m below
# what the pressure altitude would say on a standard day.
# Airport elevations and antenna heights are above the ellipsoid (MSL + ~50 m).
# Biases within the EUROCONTROL limits.
name: alps
start_time_utc: "2024-01-16T07:00:00Z"
duration_s: 3600
centre: {latitude_deg: 46.2, longitude_deg: 7.0}
sectors_per_scan: 8
seed: 41
altitude:
  reported: pressure
  qnh_hpa: 1002.0
  isa_deviation_k: -8.0
  geoid_undulation_m: 50.0
traffic:
  synthetic:
    n_aircraft: 150
    radius_m: 300000
    n_airways: 7
    airway_fraction: 0.7
    speed_min_m_s: 110
    speed_max_m_s: 250
    climb_fraction: 0.1
    airports:
      - {name: GVA, latitude_deg: 46.238, longitude_deg: 6.109, elevation_m: 461, runway_heading_deg: 225, departures: 20, arrivals: 20}
      - {name: ZRH, latitude_deg: 47.458, longitude_deg: 8.548, elevation_m: 482, runway_heading_deg: 280, departures: 25, arrivals: 25}
      - {name: MXP, latitude_deg: 45.630, longitude_deg: 8.723, elevation_m: 284, runway_heading_deg: 350, departures: 20, arrivals: 20}
      - {name: LYS, latitude_deg: 45.726, longitude_deg: 5.091, elevation_m: 300, runway_heading_deg: 355, departures: 12, arrivals: 12}
      - {name: TRN, latitude_deg: 45.200, longitude_deg: 7.650, elevation_m: 351, runway_heading_deg: 0, departures: 8, arrivals: 8}
      - {name: GNB, latitude_deg: 45.363, longitude_deg: 5.329, elevation_m: 447, runway_heading_deg: 90, departures: 3, arrivals: 3}
      - {name: SIR, latitude_deg: 46.219, longitude_deg: 7.327, elevation_m: 532, runway_heading_deg: 250, departures: 3, arrivals: 3}
      - {name: BRN, latitude_deg: 46.912, longitude_deg: 7.499, elevation_m: 560, runway_heading_deg: 320, departures: 3, arrivals: 3}
radars:
  - radar_id: DOLE
    latitude_deg: 46.425
    longitude_deg: 6.099
    height_m: 1730
    scan_period_s: 4.0
    start_azimuth_deg: 10
    max_range_m: 250000
    min_elevation_deg: -3.0
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.05
    bias: {range_offset_m: 60.0, range_gain: 2.0e-4, azimuth_offset_deg: 0.06, time_offset_s: 0.05}
  - radar_id: CHAMROUSSE
    latitude_deg: 45.120
    longitude_deg: 5.880
    height_m: 2300
    scan_period_s: 8.0
    start_azimuth_deg: 140
    max_range_m: 250000
    min_elevation_deg: -3.0
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -75.0, range_gain: -3.0e-4, azimuth_offset_deg: -0.07, time_offset_s: -0.06}
  - radar_id: PILATUS_PSR
    latitude_deg: 46.980
    longitude_deg: 8.250
    height_m: 2150
    scan_period_s: 6.0
    start_azimuth_deg: 220
    max_range_m: 180000
    min_elevation_deg: -3.0
    detection_probability: 0.90
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 4.0
    bias: {range_offset_m: 90.0, range_gain: 1.5e-4, azimuth_offset_deg: 0.09, time_offset_s: 0.04}
  - radar_id: MOTTARONE_PSR
    latitude_deg: 45.880
    longitude_deg: 8.450
    height_m: 1540
    scan_period_s: 5.0
    start_azimuth_deg: 300
    max_range_m: 160000
    min_elevation_deg: -3.0
    detection_probability: 0.91
    range_sigma_m: 30
    azimuth_sigma_deg: 0.07
    reports_altitude: false
    clutter_per_scan: 5.0
    bias: {range_offset_m: -50.0, range_gain: -1.0e-4, azimuth_offset_deg: -0.05, time_offset_s: -0.03}
