# Parameters of the live pipeline nodes (ROS parameter file: --ros-args --params-file).
# Every parameter is declared by its node with a description and range; `radar-bias param
# get NODE NAME` shows the value in force. Floats are written with a decimal point
# (a ROS double parameter rejects an integer value).
association:
  ros__parameters:
    max_batch_plots: 2000         # queued plots that trigger one chain step
    max_delay_s: 0.2              # longest a queued plot waits [s, wall clock]
    cross_radar_period_s: 5.0     # a cross-radar map at least this often while plots come in [s, wall clock]
    cross_radar_max_share: 0.25   # ... but wall-clock maps take at most this share of the node's time (a map of M s waits M / share)
    cross_radar_data_period_s: 600.0  # ... and after this much data time [s]
    cross_radar_window_s: 600.0   # tracks with a plot this recent are re-associated by each map [s, data time]
    silence_scans: 3.0            # a radar is reported silent after this many scans
    reorder_hold_s: 30.0          # a radar whose batches stop arriving holds the others this long [s, wall]
    late_hold_s: 120.0            # a radar late in delivery (announced batches not arrived) holds the others at most this long [s, wall]
    end_timeout_s: 30.0           # after the replay's end marker, finish with an ERROR once no announced batch came for this long [s, wall]
    # tracking chain (core/chain.py TrackingConfig)
    model: adaptive
    q_horizontal: 1.0
    q_vertical: 0.5
    gate_chi2: 16.0
    gate_q_scale: 1000.0
    confirm_m: 3
    confirm_n: 4
    max_missed_scans: 3.0
    max_latency_s: 30.0
    max_range_offset_m: 500.0
    max_azimuth_offset_rad: 0.008726646259971648   # 0.5 deg
    max_time_offset_s: 0.5
    window_s: 3600.0
tracker:
  ros__parameters:
    window_s: 180.0               # smoothing window per track [s, data time]
    lag_s: 30.0                   # rows become final this long behind their track's head
    end_s: 60.0                   # a track silent this long is final
    period_s: 1.0                 # look for new rows this often [s, wall clock]
    min_step_s: 10.0              # ... and smooth once the data advanced this much [s, data time]
    step_data_s: 1800.0           # smooth at once, between ticks, after this much data [s, data time]
    segment_s: 300.0              # ... a step smooths each track in segments this long, all in one batch [s, data time]
    end_timeout_s: 30.0           # bounded wait for the association's announced messages [s, wall]
    renames_file: ""              # renames after an association restart, for a restarted tracker (radar-bias pipeline: OUT.logs/tracker-renames.json)
    model: adaptive
    q_horizontal: 1.0
    q_vertical: 0.5
estimator:
  ros__parameters:
    method: parametric            # parametric | geometric | nonparametric | least-squares | maximum-likelihood
    period_s: 30.0                # estimation period [s, wall clock]
    period_data_s: 1800.0         # ... and (accumulate) once the rows advanced this much [s, data time]
    window_s: 3600.0              # sliding window of smoothed tracks [s, data time]
    min_rows: 200
    accumulate: true              # parametric: whole-stream sums of per-aircraft contributions (estimators/live/accumulate.py)
    close_after_s: 600.0          # ... an aircraft silent this long is fitted once and summed [s, data time]
    radar_silent_s: 1800.0        # ... a radar this far behind the newest row no longer holds aircraft open [s, data time]
    forget_s: 0.0                 # ... exponential forgetting of the sums (0 = off) [s, data time]
    relinearise_sigma: 0.5        # ... an open aircraft is refitted when the estimate moved this many sigma
    state_file: ""                # e.g. /var/lib/radar_bias/estimator-state.json
    end_timeout_s: 30.0           # bounded wait for the tracker's announced messages [s, wall]
    # safety gate (monitoring/gate.py): an estimate outside these bounds, or moving more than
    # max_jump_sigma from the last valid one without a confirmed change, is not applied
    gate:
      max_range_offset_m: 1000.0
      max_range_gain: 0.01
      max_azimuth_offset_rad: 0.017453292519943295   # 1 deg
      max_time_offset_s: 5.0
      max_jump_sigma: 10.0
    # EUROCONTROL limits shown per radar on /diagnostics (monitoring/limits.py)
    limits:
      range_offset_m: 100.0
      range_gain: 0.0005399568034557236              # 1 m/NM
      azimuth_offset_rad: 0.0017453292519943296      # 0.1 deg
      time_offset_s: 0.1
    # change detection on estimates of disjoint blocks of data (monitoring/change.py)
    change:
      enabled: true
      block_s: 180.0              # data time of one block estimate [s]
      settle_s: 90.0              # estimate a block once the data are this far past its end [s]
      drift_sigma: 1.5
      clip_sigma: 6.0
      suspect_sigma: 4.0
      confirm_sigma: 8.0
      min_reference_blocks: 2
      changed_hold_s: 1800.0
      post_window_s: 3600.0       # after a confirmed change, the radar's estimate from this much data since
      scale_blocks: 4             # tested blocks that only teach the scale of z (arming)
      anomaly_sigma: 6.0          # a block where anomaly_radars radars deviate more than this is left out
      anomaly_radars: 2
corrector:
  ros__parameters:
    max_range_m: 1000000.0
    state_file: ""                # the estimator's: estimates applied at start, before /bias/estimates
    end_after_stage: ""           # "" = end marker after the plots; radar-bias pipeline and the launch
                                  # file set estimator (after the final estimate too)
    gate:                         # the corrector's own safety gate (same meaning as the estimator's)
      max_range_offset_m: 1000.0
      max_range_gain: 0.01
      max_azimuth_offset_rad: 0.017453292519943295
      max_time_offset_s: 5.0
      max_jump_sigma: 10.0
replay:
  ros__parameters:
    rate: 1.0
    wait_subscribers: 1
    max_lead_s: 3600.0            # hold plots this far (data time) ahead of the slowest stage (0 = off)
    pace_timeout_s: 60.0          # a stage silent this long (wall) no longer holds the replay
    pace_headroom: 2.0            # ... and plots go at 2x that stage's measured rate, not in bursts (0 = hold only)
record:
  ros__parameters:
    storage: sqlite3
asterix_in:
  ros__parameters:
    group: 127.0.0.1              # multicast group to join (e.g. 232.1.1.31), or unicast address to bind
    port: 8600
    interface: ""                 # interface address or name for the multicast join ('' = system's choice)
    sites_file: ""                # SAC/SIC -> radar id, position, noise (config/asterix/sites.yaml layout)
    date: ""                      # YYYY-MM-DD of the records ('' = the arrival clock's)
    sectors_per_scan: 8           # batches per scan for radars that send no CAT034
    reorder_s: 1.0                # reorder buffer per radar [s, data time]
    max_time_jump_s: 60.0
    dedup_window_s: 2.0           # identical payloads this close are one datagram (two channels) [s]
    flush_after_s: 2.0            # send a radar's held plots after this much silence [s, wall]
    idle_end_s: 0.0               # end the stream after this much silence (0 = live: never)
asterix_out:
  ros__parameters:
    destination: 127.0.0.1        # where the corrected CAT048 goes (a multicast group in production)
    port: 8601
    interface: ""                 # outgoing interface address for a multicast destination
    ttl: 1                        # multicast hops
    loop: false
    max_datagram_bytes: 1400
    max_wait_s: 5.0               # records whose corrected batch does not come are sent as received
    send_uncorrected: true
