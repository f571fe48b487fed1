"""PlotBatch in its serialized form: numpy views into the CDR bytes, and corrected copies.

The corrector and the association handle thousands of small batches a second; building a
Python message object per batch and serializing it again costs more than the arithmetic.
ROS 2 messages travel as CDR (little-endian XCDR1 here): a 4-byte encapsulation header,
then the fields in order, each primitive aligned to its own size relative to the start of
the payload (after the header); a string is a uint32 length (with the NUL) then the bytes;
a sequence is a uint32 count then the elements. PlotBatch is

    std_msgs/Header header  (int32 sec, uint32 nanosec, string frame_id)
    string radar_id
    float64[] time_s, range_m, azimuth_rad, altitude_m
    uint32[] target_address, track_number

``PlotBatchView(raw)`` parses the offsets once (a dozen integer operations, no copy) and
exposes every array as a read-only numpy view. ``view.with_columns(**arrays)`` returns new
bytes with some float64 columns replaced by arrays of the same length: the layout, header
and untouched columns are copied as they are, so a corrected batch costs one bytes copy.
``ValueError`` on truncated or malformed bytes.
"""
from __future__ import annotations

import struct

import numpy as np

FLOAT_COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m")
UINT_COLUMNS = ("target_address", "track_number")
_ENCAPSULATION = 4


class PlotBatchView:
    def __init__(self, raw):
        buf = memoryview(raw).cast("B")
        if len(buf) < _ENCAPSULATION + 8 or buf[1] != 1:     # CDR_LE / PL_CDR_LE
            raise ValueError("not a little-endian CDR PlotBatch")
        self.raw = buf
        pos = _ENCAPSULATION
        self.sec, self.nanosec = struct.unpack_from("<iI", buf, pos)
        pos += 8
        self.frame_id, pos = self._string(buf, pos)
        self.radar_id, pos = self._string(buf, pos)
        self.offsets = {}
        self.lengths = {}
        for name in FLOAT_COLUMNS + UINT_COLUMNS:
            size = 8 if name in FLOAT_COLUMNS else 4
            pos = self._align(pos, 4)
            if pos + 4 > len(buf):
                raise ValueError("truncated PlotBatch")
            (n,) = struct.unpack_from("<I", buf, pos)
            pos += 4
            if n:
                pos = self._align(pos, size)
            if pos + n * size > len(buf):
                raise ValueError("truncated PlotBatch")
            self.offsets[name], self.lengths[name] = pos, n
            pos += n * size

    @staticmethod
    def _align(pos, size):
        rel = pos - _ENCAPSULATION
        return pos + (-rel) % size

    @classmethod
    def _string(cls, buf, pos):
        pos = cls._align(pos, 4)
        if pos + 4 > len(buf):
            raise ValueError("truncated PlotBatch")
        (n,) = struct.unpack_from("<I", buf, pos)
        if pos + 4 + n > len(buf):
            raise ValueError("truncated PlotBatch")
        text = bytes(buf[pos + 4:pos + 4 + max(n - 1, 0)]).decode("utf-8", "replace")
        return text, pos + 4 + n

    @property
    def stamp_s(self) -> float:
        return self.sec + 1e-9 * self.nanosec

    def column(self, name) -> np.ndarray:
        dtype = np.float64 if name in FLOAT_COLUMNS else np.uint32
        return np.frombuffer(self.raw, dtype=dtype, count=self.lengths[name], offset=self.offsets[name])

    def columns(self) -> dict:
        return {name: self.column(name) for name in FLOAT_COLUMNS + UINT_COLUMNS}

    def equal_lengths(self) -> bool:
        return len(set(self.lengths.values())) == 1

    def with_columns(self, **arrays) -> bytes:
        """The batch with float64 columns replaced (same lengths), as new CDR bytes."""
        out = bytearray(self.raw)
        for name, values in arrays.items():
            if name not in FLOAT_COLUMNS:
                raise ValueError(f"only {FLOAT_COLUMNS} can be replaced")
            values = np.asarray(values, dtype="<f8")
            if values.shape != (self.lengths[name],):
                raise ValueError(f"{name}: {values.shape[0]} values for {self.lengths[name]} slots")
            o = self.offsets[name]
            out[o:o + 8 * len(values)] = values.tobytes()
        return bytes(out)
