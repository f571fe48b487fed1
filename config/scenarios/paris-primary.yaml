# Two primary radars among five over the real Paris traffic (issue 12): three hours of
# cleaned ADS-B trajectories (OpenSky Network, 2021-10-07 12:00-15:00 UTC; see
# data/adsb/README.md) seen by three Mode S radars and two primary radars (no altitude,
# no address, clutter): an en-route PSR east of Paris and a 4-s approach PSR at Roissy,
# close under the traffic climbing out of and descending into the Paris airports.
# Biases within the EUROCONTROL limits (range < 100 m, gain < 1 m/NM, azimuth < 0.1 deg,
# time < 100 ms). Reported altitude: the trajectory's height above the ellipsoid (the
# pressure-altitude effect is paris-pressure.yaml's).
name: paris-primary
start_time_s: null          # start of the recording
duration_s: null            # to its end
centre: {latitude_deg: 48.86, longitude_deg: 2.35}
sectors_per_scan: 8
seed: 21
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
    detection_probability: 0.97
    range_sigma_m: 40
    azimuth_sigma_deg: 0.055
    bias: {range_offset_m: 65.0, range_gain: 2.5e-4, azimuth_offset_deg: 0.07, time_offset_s: 0.06}
  - radar_id: PAR_SW
    latitude_deg: 48.45
    longitude_deg: 1.70
    height_m: 210
    scan_period_s: 8.0
    start_azimuth_deg: 150
    max_range_m: 260000
    detection_probability: 0.95
    range_sigma_m: 60
    azimuth_sigma_deg: 0.07
    bias: {range_offset_m: -80.0, range_gain: -3.5e-4, azimuth_offset_deg: -0.08, time_offset_s: -0.07}
  - radar_id: PAR_W
    latitude_deg: 49.05
    longitude_deg: 1.25
    height_m: 180
    scan_period_s: 10.0
    start_azimuth_deg: 250
    max_range_m: 250000
    detection_probability: 0.96
    range_sigma_m: 50
    azimuth_sigma_deg: 0.06
    bias: {range_offset_m: 40.0, range_gain: 1.0e-4, azimuth_offset_deg: 0.04, time_offset_s: 0.03}
  - radar_id: PAR_E_PSR
    latitude_deg: 48.80
    longitude_deg: 3.40
    height_m: 140
    scan_period_s: 6.0
    start_azimuth_deg: 270
    max_range_m: 200000
    detection_probability: 0.90
    range_sigma_m: 35
    azimuth_sigma_deg: 0.06
    reports_altitude: false
    clutter_per_scan: 4.0
    bias: {range_offset_m: 85.0, range_gain: 1.5e-4, azimuth_offset_deg: 0.09, time_offset_s: 0.04}
  - radar_id: CDG_PSR
    latitude_deg: 49.01
    longitude_deg: 2.55
    height_m: 150
    scan_period_s: 4.0
    start_azimuth_deg: 90
    max_range_m: 110000
    detection_probability: 0.92
    range_sigma_m: 30
    azimuth_sigma_deg: 0.08
    reports_altitude: false
    clutter_per_scan: 6.0
    bias: {range_offset_m: -55.0, range_gain: -2.0e-4, azimuth_offset_deg: -0.06, time_offset_s: -0.05}
