"""Bias fields: per-radar range and azimuth biases as functions of horizontal position.

The nonparametric estimator (seed section 3) produces, for every radar, its range
offset and azimuth offset on the nodes of a regular grid in the horizontal plane of a
common local ENU frame. ``BiasField`` holds those values and evaluates them anywhere by
bilinear interpolation.

File format (``.npz``, numpy's zip of arrays, written by ``save_field`` and read by
``load_field``; ``.json`` holds the same keys with arrays as nested lists):

===================  ============  =====================================================
key                  shape         meaning
===================  ============  =====================================================
format               ()            the string ``"radar_bias.field/1"``
method               ()            estimator that produced it, e.g. ``"nonparametric"``
radar_ids            (m,)          radar_id of each radar, in the order of the arrays
frame                (3,)          ENU frame origin: latitude_rad, longitude_rad, height_m
east_m               (nx,)         grid axis, east coordinate of the node columns, ascending
north_m              (ny,)         grid axis, north coordinate of the node rows, ascending
range_offset_m       (m, ny, nx)   range offset of radar k at node (north_m[j], east_m[i])
azimuth_offset_rad   (m, ny, nx)   azimuth offset, same layout
support              (m, ny, nx)   data weight behind each node (0: value extrapolated
                                   by the smoothness criterion only)
===================  ============  =====================================================

The field is defined over the rectangle spanned by the axes; outside it,
``BiasField.evaluate`` clamps to the nearest edge.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radar_bias.model.geodesy import LocalFrame

FORMAT = "radar_bias.field/1"


@dataclass
class BiasField:
    """Range/azimuth bias of each radar on a regular grid of the ENU horizontal plane."""

    radar_ids: list
    frame: LocalFrame
    east_m: np.ndarray
    north_m: np.ndarray
    range_offset_m: np.ndarray
    azimuth_offset_rad: np.ndarray
    support: np.ndarray
    method: str = "nonparametric"

    def __post_init__(self):
        self.radar_ids = [str(r) for r in self.radar_ids]
        self.east_m = np.asarray(self.east_m, dtype=float)
        self.north_m = np.asarray(self.north_m, dtype=float)
        shape = (len(self.radar_ids), self.north_m.size, self.east_m.size)
        for name in ("range_offset_m", "azimuth_offset_rad", "support"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"BiasField.{name} has shape {arr.shape}, expected {shape}")
            setattr(self, name, arr)
        for axis in (self.east_m, self.north_m):
            if axis.size < 2 or not np.all(np.diff(axis) > 0):
                raise ValueError("BiasField axes need >= 2 strictly ascending values")

    def radar_index(self, radar_id: str) -> int:
        return self.radar_ids.index(radar_id)

    def _cell_weights(self, east, north):
        """Bilinear interpolation: lower-left node indices and fractions, clamped."""
        def axis_pos(axis, x):
            x = np.clip(np.asarray(x, dtype=float), axis[0], axis[-1])
            i = np.clip(np.searchsorted(axis, x, side="right") - 1, 0, axis.size - 2)
            return i, (x - axis[i]) / (axis[i + 1] - axis[i])
        ie, fe = axis_pos(self.east_m, east)
        jn, fn = axis_pos(self.north_m, north)
        return ie, fe, jn, fn

    def _interp(self, values, east, north):
        ie, fe, jn, fn = self._cell_weights(east, north)
        return ((1 - fe) * (1 - fn) * values[jn, ie] + fe * (1 - fn) * values[jn, ie + 1]
                + (1 - fe) * fn * values[jn + 1, ie] + fe * fn * values[jn + 1, ie + 1])

    def evaluate(self, radar, east_m, north_m):
        """(range_offset_m, azimuth_offset_rad) of ``radar`` (index or radar_id) at the
        horizontal ENU positions (east_m, north_m), by bilinear interpolation."""
        k = self.radar_index(radar) if isinstance(radar, str) else int(radar)
        return (self._interp(self.range_offset_m[k], east_m, north_m),
                self._interp(self.azimuth_offset_rad[k], east_m, north_m))

    def node_positions(self):
        """(east, north) of every node, each of shape (ny, nx)."""
        return np.meshgrid(self.east_m, self.north_m)

    # ----------------------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        """JSON-ready dictionary with the keys of the file format."""
        return {
            "format": FORMAT,
            "method": self.method,
            "radar_ids": list(self.radar_ids),
            "frame": [float(self.frame.lat_rad), float(self.frame.lon_rad),
                      float(self.frame.height_m)],
            "east_m": self.east_m.tolist(),
            "north_m": self.north_m.tolist(),
            "range_offset_m": self.range_offset_m.tolist(),
            "azimuth_offset_rad": self.azimuth_offset_rad.tolist(),
            "support": self.support.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "BiasField":
        fmt = str(np.asarray(d.get("format", "")).item())  # str, or a 0-d array from .npz
        if fmt != FORMAT:
            raise ValueError(f"not a bias field file (format {fmt!r}, expected {FORMAT!r})")
        lat, lon, h = (float(v) for v in np.asarray(d["frame"], dtype=float))
        return cls(radar_ids=[str(r) for r in np.asarray(d["radar_ids"]).tolist()],
                   frame=LocalFrame(lat, lon, h),
                   east_m=np.asarray(d["east_m"], dtype=float),
                   north_m=np.asarray(d["north_m"], dtype=float),
                   range_offset_m=np.asarray(d["range_offset_m"], dtype=float),
                   azimuth_offset_rad=np.asarray(d["azimuth_offset_rad"], dtype=float),
                   support=np.asarray(d["support"], dtype=float),
                   method=str(np.asarray(d.get("method", "nonparametric")).item()))


def save_field(field: BiasField, path) -> Path:
    """Write ``field`` to ``path``: ``.json`` as JSON, anything else as ``.npz``."""
    path = Path(path)
    d = field.to_dict()
    if path.suffix == ".json":
        path.write_text(json.dumps(d))
        return path
    arrays = {k: np.asarray(v) for k, v in d.items()}
    arrays["radar_ids"] = np.asarray(field.radar_ids, dtype=str)
    with open(path, "wb") as fh:  # a file handle keeps numpy from appending ".npz"
        np.savez_compressed(fh, **arrays)
    return path


def load_field(path) -> BiasField:
    """Read a field written by ``save_field`` (``.json`` or ``.npz``)."""
    path = Path(path)
    if path.suffix == ".json":
        return BiasField.from_dict(json.loads(path.read_text()))
    with np.load(path, allow_pickle=False) as data:
        return BiasField.from_dict({k: data[k] for k in data.files})
