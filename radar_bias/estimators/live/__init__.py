"""Estimation over a live stream: what the estimator node runs each period.

``window.EstimateWindow`` keeps the smoothed rows of the last ``window_s`` (and the open
tracks); ``accumulate.StreamAccumulator`` sums each finished aircraft's contribution to the
normal equations once, so a period's cost does not grow with the stream; ``blocks.BlockWindows``
cuts the stream into disjoint blocks of data time whose estimates feed the change detector.

May import: radar_bias.model, radar_bias.tracking, radar_bias.estimators (the methods).
"""
