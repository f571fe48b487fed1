# Three primary radars among five over the real Paris traffic, with pressure altitudes: a
# hard case of the lead's own (issue 12/14), combining paris-primary.yaml's five radars
# (PAR_W made primary, on a 900-m hill, with clutter and a 0.25-s time offset, beyond the
# EUROCONTROL 100 ms) with paris-pressure.yaml's day (QNH 1028 hPa, ISA +12 K, geoid 45 m;
# the recorded ADS-B altitude read as pressure altitude). Only two radars report altitude.
# On it the live accumulator's aircraft test rejected 192 of 239 aircraft before 425c1ed
# (README, bench_accumulate), and a busy association was killed by the watchdog before
# ff2a6f1 (README, supervision).
name: paris-three-primary
start_time_s: null
duration_s: null
centre:
  latitude_deg: 48.86
  longitude_deg: 2.35
sectors_per_scan: 8
seed: 21
traffic:
  adsb:
    path: ../../data/adsb/paris-2021-10-07.json.gz
    max_gap_s: 20
    min_segment_s: 60
    step_s: 1.0
    max_altitude_jump_m: 300
    recorded_altitude: pressure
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
  bias:
    range_offset_m: 65.0
    range_gain: 0.00025
    azimuth_offset_deg: 0.07
    time_offset_s: 0.06
- radar_id: PAR_SW
  latitude_deg: 48.45
  longitude_deg: 1.7
  height_m: 210
  scan_period_s: 8.0
  start_azimuth_deg: 150
  max_range_m: 260000
  detection_probability: 0.95
  range_sigma_m: 60
  azimuth_sigma_deg: 0.07
  bias:
    range_offset_m: -80.0
    range_gain: -0.00035
    azimuth_offset_deg: -0.08
    time_offset_s: -0.07
- radar_id: PAR_W_PSR
  latitude_deg: 49.05
  longitude_deg: 1.25
  height_m: 900
  scan_period_s: 10.0
  start_azimuth_deg: 250
  max_range_m: 250000
  detection_probability: 0.96
  range_sigma_m: 50
  azimuth_sigma_deg: 0.06
  bias:
    range_offset_m: 40.0
    range_gain: 0.0001
    azimuth_offset_deg: 0.04
    time_offset_s: 0.25
  reports_altitude: false
  clutter_per_scan: 3.0
- radar_id: PAR_E_PSR
  latitude_deg: 48.8
  longitude_deg: 3.4
  height_m: 140
  scan_period_s: 6.0
  start_azimuth_deg: 270
  max_range_m: 200000
  detection_probability: 0.9
  range_sigma_m: 35
  azimuth_sigma_deg: 0.06
  reports_altitude: false
  clutter_per_scan: 4.0
  bias:
    range_offset_m: 85.0
    range_gain: 0.00015
    azimuth_offset_deg: 0.09
    time_offset_s: 0.04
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
  bias:
    range_offset_m: -55.0
    range_gain: -0.0002
    azimuth_offset_deg: -0.06
    time_offset_s: -0.05
altitude:
  reported: pressure
  qnh_hpa: 1028.0
  isa_deviation_k: 12.0
  geoid_undulation_m: 45.0
