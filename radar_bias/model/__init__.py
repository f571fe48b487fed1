"""The data model and geometry every stage shares: radar sites, bias sets, plot tables
(struct of numpy arrays), spatially varying bias fields, WGS-84 / local-frame geodesy, and the standard atmosphere
(pressure altitude of a height on a given day).

May import: numpy only (nothing else of radar_bias).
"""
