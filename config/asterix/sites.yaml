# Sites of ASTERIX sources: SAC/SIC -> radar id, position and noise (radar-bias import
# --sites, asterix_in's sites_file parameter). Layout: radar_bias/io/asterix/sites.py.
# A radar not listed here gets its position from CAT034 I120 where it sends one.
defaults:
  range_sigma_m: 50.0
  azimuth_sigma_deg: 0.06
  scan_period_s: 4.0
  position_tolerance_m: 200.0
  height_tolerance_m: 100.0
sites:
  # Barcelona Mode S radar (the position used by UPC EETAC's PGTA course material)
  - sac: 20
    sic: 129
    radar_id: BCN
    name: Barcelona
    latitude_deg: 41.30070233
    longitude_deg: 2.1020582
    height_m: 27.257
    range_sigma_m: 30.0
    azimuth_sigma_deg: 0.04
