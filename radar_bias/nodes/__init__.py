"""One ROS 2 node per pipeline stage, each its own executable (setup.py). Nodes are thin:
parameters -> config objects, messages <-> arrays, timers, QoS; the work is in the core.

May import: everything below (model, io, sim, tracking, estimators, monitoring, evaluation, ros).
"""
