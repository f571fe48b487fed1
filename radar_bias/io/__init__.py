"""Reading and writing data: rosbag2 directories with the contract's messages (rosbags),
the CDR fast path for PlotBatch, the estimator's state file, and ASTERIX.

May import: radar_bias.model.
"""
