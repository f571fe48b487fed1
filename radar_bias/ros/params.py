"""ROS parameters of the pipeline nodes: declaration with descriptors, config objects from
parameters, and run-time changes validated by the core config's ``validate()``.

``declare(node, name, default, description, ...)`` declares one parameter with a
ParameterDescriptor (description, numeric range, read_only for structural settings) and
returns its value. ``declare_config(node, config_cls, ...)`` declares every field of a core
config dataclass (``TrackingConfig``, an estimator's config) under an optional prefix.

``ParameterGuard`` is the ``add_on_set_parameters_callback``: it rebuilds the candidate
configuration from the current values plus the proposed ones, runs the node's ``check``
(which raises ValueError with the reason, typically via the core ``validate()``), and
either accepts (then calls ``apply`` with the full new value set) or rejects with the
reason, leaving every old value in place.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, fields

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter

# descriptions and ranges of TrackingConfig fields (see tracking/chain.py and tracking/ekf.py)
TRACKING_DOC = {
    "model": ("filter model: cv | adaptive (manoeuvre-adaptive process noise)", None),
    "q_horizontal": ("process noise spectral density, east/north [m^2/s^3]", (1e-6, 1e4)),
    "q_vertical": ("process noise spectral density, up [m^2/s^3]", (1e-6, 1e4)),
    "q_scale_max": ("adaptive filter: largest factor on q", (1.0, 1e4)),
    "nis_fading": ("adaptive filter: fading factor of the NIS average", (1e-3, 1.0)),
    "altitude_sigma_m": ("reported altitude noise, 1 sigma [m]", (0.1, 1e4)),
    "assumed_altitude_m": ("pseudo height of plots without altitude [m]", (0.0, 30000.0)),
    "assumed_altitude_sigma_m": ("sigma of that pseudo height [m]", (1.0, 1e5)),
    "init_speed_sigma_mps": ("horizontal speed sigma at track start [m/s]", (1.0, 2000.0)),
    "init_vspeed_sigma_mps": ("vertical speed sigma at track start [m/s]", (0.1, 500.0)),
    "gate_chi2": ("plot-to-track gate, Mahalanobis^2 (3 dof)", (0.1, 1e4)),
    "gate_q_scale": ("manoeuvre gate: process noise factor tried when the gate fails", (1.0, 1e6)),
    "confirm_m": ("M of N track confirmation: hits", (1, 100)),
    "confirm_n": ("M of N track confirmation: scans", (1, 100)),
    "max_missed_scans": ("confirmed track deleted after this many scans without a plot", (1.0, 100.0)),
    "min_speed_mps": ("slower tracks never confirm (clutter) [m/s]", (0.0, 1000.0)),
    "max_speed_mps": ("faster tracks never confirm [m/s]", (1.0, 5000.0)),
    "chunks_per_scan": ("processing chunks per shortest scan period (> 1)", (1.0, 64.0)),
    "max_latency_s": ("a silent radar stalls the others at most this long [s]", (0.1, 3600.0)),
    "use_address": ("associate by Mode S address where present", None),
    "break_doubtful": ("a track without address taking a plot only through the manoeuvre gate "
                       "after a missed scan continues under a new track id", None),
    "max_range_offset_m": ("cross-radar gate: largest range offset [m]", (0.0, 1e4)),
    "max_azimuth_offset_rad": ("cross-radar gate: largest azimuth offset [rad]", (0.0, 0.5)),
    "max_time_offset_s": ("cross-radar gate: largest time-stamp offset [s]", (0.0, 60.0)),
    "max_range_gain": ("cross-radar gate: largest range gain", (0.0, 0.1)),
    "max_altitude_difference_m": ("cross-radar gate: largest altitude difference [m]", (0.0, 1e4)),
    "pair_sample_s": ("cross-radar track comparison step [s]", (0.1, 600.0)),
    "pair_min_samples": ("cross-radar: least in-gate samples", (1, 10000)),
    "pair_min_fraction": ("cross-radar: least fraction of samples in the gate", (1e-3, 1.0)),
    "window_s": ("tracking window: plots older than this are forgotten [s]", (1.0, 86400.0)),
    "max_range_m": ("plots beyond this range are rejected [m]", (1.0, 1e7)),
}
# structural: fixed for the life of the chain
TRACKING_READ_ONLY = {"chunks_per_scan", "window_s"}


def _descriptor(description, value, read_only=False, value_range=None, dynamic=False):
    d = ParameterDescriptor(description=description, read_only=read_only,
                            dynamic_typing=dynamic)
    if value_range is not None and not isinstance(value, bool):
        lo, hi = value_range
        if isinstance(value, int) and isinstance(lo, int) and isinstance(hi, int):
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        elif isinstance(value, (int, float)):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                         step=0.0)]
    return d


def declare(node, name, default, description, read_only=False, value_range=None):
    """Declare one parameter with its descriptor; returns the value (file or default)."""
    if isinstance(default, list) and not default:
        # empty lists have no type of their own: string arrays here
        default = Parameter.Type.STRING_ARRAY
        from rclpy.exceptions import ParameterUninitializedException
        node.declare_parameter(name, default, _descriptor(description, None, read_only))
        try:
            value = node.get_parameter(name).value
        except ParameterUninitializedException:
            return []
        return list(value) if value is not None else []
    node.declare_parameter(name, default, _descriptor(description, default, read_only, value_range))
    value = node.get_parameter(name).value
    return list(value) if isinstance(value, (list, tuple)) else value


def field_default(f):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    raise ValueError(f"field {f.name} has no default")


def _ros_value(v):
    """Python default -> a ROS parameter value of a definite type (floats stay floats)."""
    if isinstance(v, float) and math.isfinite(v) and v == int(v):
        return float(v)
    return v


def declare_config(node, config_cls, prefix="", docs=None, read_only=(), skip=()) -> dict:
    """Declare every field of ``config_cls`` (``<prefix>.<field>``); returns {field: value}."""
    docs = docs or {}
    out = {}
    for f in fields(config_cls):
        if f.name in skip:
            continue
        default = _ros_value(field_default(f))
        if isinstance(default, int) and not isinstance(default, bool) and f.type in ("float", float):
            default = float(default)
        desc, rng = docs.get(f.name, (f"{config_cls.__name__}.{f.name}", None))
        name = f"{prefix}.{f.name}" if prefix else f.name
        out[f.name] = declare(node, name, default, desc, read_only=f.name in read_only, value_range=rng)
    return out


class ParameterGuard:
    """Validating on-set-parameters callback (module docstring).

    ``check(values)`` gets {name: value} of every parameter of the node with the proposed
    changes applied and raises ValueError to reject; ``apply(values, changed)`` is called
    after a successful check with the names that changed.
    """

    def __init__(self, node, check, apply):
        self.node, self.check, self.apply = node, check, apply
        self.rejected = 0
        node.add_on_set_parameters_callback(self)

    def __call__(self, params):
        values = {name: p.value for name, p in self.node._parameters.items()}
        changed = []
        for p in params:
            values[p.name] = p.value
            changed.append(p.name)
        try:
            self.check(values)
        except (ValueError, TypeError) as exc:
            self.rejected += 1
            reason = f"rejected {', '.join(changed)}: {exc}"
            self.node.get_logger().error(reason)
            return SetParametersResult(successful=False, reason=reason)
        self.apply(values, changed)
        self.node.get_logger().info("parameters changed: " + ", ".join(
            f"{n}={values[n]!r}" for n in changed))
        return SetParametersResult(successful=True, reason="")


def prefixed(values: dict, prefix: str) -> dict:
    """{field: value} of the parameters named ``<prefix>.<field>``."""
    head = prefix + "."
    return {k[len(head):]: v for k, v in values.items() if k.startswith(head)}


# monitoring (monitoring/gate.py, limits.py, change.py): parameters gate.*, limits.*, change.*
GATE_DOC = {
    "max_range_offset_m": ("safety gate: largest plausible |range offset| [m]", (1.0, 1e5)),
    "max_range_gain": ("safety gate: largest plausible |range gain|", (1e-6, 1.0)),
    "max_azimuth_offset_rad": ("safety gate: largest plausible |azimuth offset| [rad]", (1e-6, 1.0)),
    "max_time_offset_s": ("safety gate: largest plausible |time offset| [s]", (1e-4, 3600.0)),
    "max_jump_sigma": ("safety gate: largest move from the last valid estimate without a "
                       "confirmed change [sigma of the difference]", (0.1, 1e6)),
}
LIMITS_DOC = {
    "range_offset_m": ("EUROCONTROL limit on the range bias [m]", (1e-3, 1e5)),
    "range_gain": ("EUROCONTROL limit on the range gain (1 m/NM = 1/1852)", (1e-9, 1.0)),
    "azimuth_offset_rad": ("EUROCONTROL limit on the azimuth bias [rad]", (1e-9, 1.0)),
    "time_offset_s": ("EUROCONTROL limit on the time-stamp bias [s]", (1e-6, 3600.0)),
}
CHANGE_DOC = {
    "block_s": ("change detection: data time of one block estimate [s]", (10.0, 86400.0)),
    "settle_s": ("change detection: estimate a block once the data are this far past its end [s]",
                 (0.0, 86400.0)),
    "drift_sigma": ("change detection: CUSUM drift kappa [block sigma]", (0.0, 100.0)),
    "clip_sigma": ("change detection: largest |z| one block adds [block sigma]", (0.1, 1000.0)),
    "suspect_sigma": ("change detection: CUSUM sum at which a change is suspected", (0.1, 1e4)),
    "confirm_sigma": ("change detection: CUSUM sum at which a change is confirmed", (0.1, 1e4)),
    "min_reference_blocks": ("change detection: blocks in the reference before testing", (1, 10000)),
    "changed_hold_s": ("change detection: a confirmed change is shown this long [s, data time]",
                       (0.0, 1e7)),
    "enabled": ("change detection on estimates of disjoint blocks of data", None),
    "scale_blocks": ("change detection: tested blocks that only teach the scale of z (arming)", (1, 10000)),
    "anomaly_sigma": ("change detection: a block where several radars deviate more than this is "
                      "left out [sigma]", (0.1, 1e4)),
    "anomaly_radars": ("change detection: ... this many radars", (2, 1000)),
    "post_window_s": ("after a confirmed change, the radar's estimate comes from at most this much "
                      "data since the change [s, data time]", (60.0, 1e7)),
}
