"""Bias estimators and their registry.

``ESTIMATORS`` maps a method name (parametric, geometric, nonparametric, least-squares,
maximum-likelihood) to its Estimator class; ``make_estimator(name, params)`` builds one
from ROS-parameter-like names. Importing this package imports every estimator module that
exists, each registering itself with ``@register_estimator``.

May import: radar_bias.model, radar_bias.tracking.
"""
import importlib

from radar_bias.estimators.base import (ESTIMATORS, EstimateResult, Estimator,  # noqa: F401
                                        EstimatorConfig, EstimatorInput, make_estimator,
                                        register_estimator)

METHOD_MODULES = ("parametric", "geometric", "nonparametric", "least_squares",
                  "maximum_likelihood")
METHODS = ("parametric", "geometric", "nonparametric", "least-squares", "maximum-likelihood")

for _module in METHOD_MODULES:
    try:
        importlib.import_module(f"radar_bias.estimators.{_module}")
    except ModuleNotFoundError as _exc:   # a method not written yet
        if _exc.name != f"radar_bias.estimators.{_module}":
            raise
