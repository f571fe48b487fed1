"""Judging estimates: the Cramer-Rao bound, running methods over bags, errors against truth,
misalignment between radars before and after correction, parameter sweeps, the report.

May import: radar_bias.model, io, sim, tracking, estimators, monitoring.
"""
