# Pressure altitude on a warm high-pressure day (issue 12): three Mode S radars over the
# real Paris traffic (three hours of cleaned ADS-B, OpenSky Network, 2021-10-07; see
# data/adsb/README.md), reporting altitude as real Mode C/S does.
#
# The recorded ADS-B altitude is barometric: it is read as the pressure altitude of that
# day (adsb.recorded_altitude: pressure) and converted to the true height above the
# WGS-84 ellipsoid with the ISA hypsometric relation (radar_bias.model.atmosphere): QNH
# 1028 hPa, 12 K warmer than ISA, geoid 45 m above the ellipsoid (about right for Paris).
# The radars report the pressure altitude of the true height on the same day
# (altitude.reported: pressure), so they give back the recorded flight levels, in 25-ft
# (Mode S) steps and, for PAR_SE, 100-ft (Mode C) steps; in climbs, the rounding of the
# smooth altitude the record was quantised from (adsb.altitude_smoothing_s, default 16 s:
# radar_bias/sim/adsb.py), not the record of the nearest second. True height minus reported
# altitude: about 170 m near the ground, 350 m at FL100, 630 m at FL350.
# Biases within the EUROCONTROL limits.
name: paris-pressure
start_time_s: null          # start of the recording
duration_s: null            # to its end
centre: {latitude_deg: 48.86, longitude_deg: 2.35}
sectors_per_scan: 8
seed: 31
altitude:
  reported: pressure
  qnh_hpa: 1028.0
  isa_deviation_k: 12.0
  geoid_undulation_m: 45.0
traffic:
  adsb:
    path: ../../data/adsb/paris-2021-10-07.json.gz   # relative to this file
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
    bias: {range_offset_m: 70.0, range_gain: 3.0e-4, azimuth_offset_deg: 0.06, time_offset_s: 0.05}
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
    bias: {range_offset_m: -90.0, range_gain: -4.0e-4, azimuth_offset_deg: -0.09, time_offset_s: -0.08}
  - radar_id: PAR_SE
    latitude_deg: 48.40
    longitude_deg: 3.10
    height_m: 170
    scan_period_s: 12.0
    start_azimuth_deg: 270
    max_range_m: 250000
    detection_probability: 0.94
    range_sigma_m: 70
    azimuth_sigma_deg: 0.08
    altitude_quantum_ft: 100
    bias: {range_offset_m: 45.0, range_gain: 1.5e-4, azimuth_offset_deg: 0.08, time_offset_s: 0.03}
