"""Scenario bags read back with their scenario: the configuration the simulator stored in
the bag's ``custom_data`` and the spatially varying bias field rebuilt from it.

``io.bag.read_bag`` reads any contract bag; this adds what only the simulator knows.
"""
from __future__ import annotations

import json

from radar_bias.io.bag import BagContents, read_bag
from radar_bias.sim.radar import BiasField
from radar_bias.sim.scenario import scenario_from_dict


def attach_scenario(bag: BagContents) -> BagContents:
    """Fill ``bag.config`` and ``bag.bias_field`` from its custom data (in place; None
    where the bag holds no scenario or one of another simulator version)."""
    if "radar_bias/scenario" not in bag.custom:
        return bag
    cfg = json.loads(bag.custom["radar_bias/scenario"])
    source = cfg.pop("source_path", None)
    try:
        config = scenario_from_dict(cfg, source_path=source)
    except ValueError:
        return bag  # written by another version of the simulator
    start = float(bag.custom.get("radar_bias/start_time_s", config.start_time_s or 0.0))
    bag.config = config
    bag.bias_field = BiasField.from_config(config.radars, start)
    return bag


def read_scenario_bag(path, truth: bool = True) -> BagContents:
    """``read_bag`` plus the scenario configuration and bias field, where present
    (``truth=False``: without the per-plot truth topics, see ``read_bag``)."""
    return attach_scenario(read_bag(path, truth=truth))
