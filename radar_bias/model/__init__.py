"""The data model and geometry every stage shares: radar sites, bias sets, plot tables
(struct of numpy arrays), spatially varying bias fields, WGS-84 / local-frame geodesy, and the standard atmosphere
(pressure altitude of a height on a given day); and the process's work counter that long
computations tick so that the watchdog sees a working node move (``work``).

May import: numpy only (nothing else of radar_bias).
"""
