"""rclpy adapters shared by the nodes and the live commands: message <-> array conversion,
QoS profiles, parameter declaration and validation, the spin loop, /diagnostics.

May import: radar_bias.model, io, tracking, estimators, monitoring (and rclpy).
"""
