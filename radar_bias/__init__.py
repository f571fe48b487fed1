"""radar_bias: estimation of ATC surveillance-radar biases from overlapping coverage.

Packages, bottom to top (each imports only those below it; ``test/test_layers.py``
checks this):

    model        data model (sites, plots, biases, bias fields) and WGS-84 geometry
    io           bags, CDR fast paths, estimate state files, ASTERIX
    sim          scenario simulator (synthetic and recorded ADS-B traffic, radars)
    tracking     plots -> tracks -> aircraft, Kalman filtering and RTS smoothing
    estimators   the five bias estimators and the live estimation window
    evaluation   CRLB, errors against truth, misalignment, sweeps, the report
    ros          rclpy adapters shared by the nodes: messages, QoS, parameters, diagnostics
    nodes        one ROS 2 node per pipeline stage
    commands     the ``radar-bias`` subcommands (cli.py dispatches to them)
"""
