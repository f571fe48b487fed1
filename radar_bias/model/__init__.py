"""The data model and geometry every stage shares: radar sites, bias sets, plot tables
(struct of numpy arrays), spatially varying bias fields, and WGS-84 / local-frame geodesy.

May import: numpy only (nothing else of radar_bias).
"""
