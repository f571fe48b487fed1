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

``PlotBatchView(raw)`` parses the offsets once (no copy) and exposes every array as a
read-only numpy view. With the two string lengths known, a batch whose six arrays have
the same length n has a fixed layout: the four float64 arrays lie ``8 n + 8`` bytes apart
(n values, then the next count padded to 8) and the two uint32 arrays ``4 n + 4`` apart.
The parse therefore checks all six counts with one cached ``struct.Struct`` per (alignment,
n) and, when they agree (``view.n`` is then the common length), ``floats()`` / ``uints()``
give each group as one strided (rows, n) array; only a batch of unequal lengths takes the
field-by-field walk (``view.n`` is None). This matters because a batch holds ~5 plots:
the per-message Python calls, not the data, are the cost.
``encode_plot_batch`` writes a batch's CDR bytes straight from its arrays (the same bytes as
a serialised message object, which costs ~10x more for a few plots).
``view.with_columns(**arrays)`` returns new bytes with some float64 columns replaced by
arrays of the same length: the layout, header and untouched columns are copied as they
are, so a corrected batch costs one bytes copy (``float_copy()``: the same through one
writable strided view, for callers that write the rows themselves). ``ValueError`` on truncated or malformed
bytes.
"""
from __future__ import annotations

import struct

import numpy as np

FLOAT_COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m")
UINT_COLUMNS = ("target_address", "track_number")
_ENCAPSULATION = 4
_HEAD = struct.Struct("<iII")        # sec, nanosec, frame_id length (at byte 4)
_U32 = struct.Struct("<I")
_LAYOUTS = {}                         # (time_s count position % 8, n) -> _Layout
_MAX_LAYOUTS = 4096


def _align(pos, size):
    return pos + (-(pos - _ENCAPSULATION)) % size


class _Layout:
    """Where everything lies when the six arrays share one length ``n``, relative to the
    time_s count at a 4-aligned position ``q`` with ``q % 8 == phase``."""

    __slots__ = ("counts", "expect", "floats", "uints", "end")

    def __init__(self, phase, n):
        q0 = 8 + phase                    # a position with that alignment
        fmt, pos, offsets = ["<"], q0, []
        for name in FLOAT_COLUMNS + UINT_COLUMNS:
            size = 8 if name in FLOAT_COLUMNS else 4
            start = _align(pos, 4)
            fmt.append(f"{start - pos}xI")
            pos = start + 4
            data = _align(pos, size) if n else pos
            offsets.append(data - q0)
            fmt.append(f"{data - pos + n * size}x")
            pos = data + n * size
        self.counts = struct.Struct("".join(fmt))
        self.expect = (n,) * 6
        self.floats, self.uints = offsets[0], offsets[4]
        self.end = pos - q0


def _layout(phase, n):
    lay = _LAYOUTS.get((phase, n))
    if lay is None:
        lay = _Layout(phase, n)
        if len(_LAYOUTS) >= _MAX_LAYOUTS:     # odd lengths from a bad source: do not grow for ever
            _LAYOUTS.clear()
        _LAYOUTS[(phase, n)] = lay
    return lay


class PlotBatchView:
    # slots: a view is built per message; _offsets/_lengths are only set when asked for
    # (or by the field-by-field walk)
    __slots__ = ("raw", "sec", "nanosec", "_frame", "radar_id", "n", "_f", "_u",
                 "_offsets", "_lengths")

    def __init__(self, raw):
        buf = raw if type(raw) is bytes else memoryview(raw).cast("B")
        size = len(buf)
        if size < _ENCAPSULATION + 8 or buf[1] != 1:     # CDR_LE / PL_CDR_LE
            raise ValueError("not a little-endian CDR PlotBatch")
        self.raw = buf
        if size < 16:
            raise ValueError("truncated PlotBatch")
        self.sec, self.nanosec, l1 = _HEAD.unpack_from(buf, 4)
        p = 16 + l1                                      # frame_id: count at 12, text after
        if p > size:
            raise ValueError("truncated PlotBatch")
        self._frame = (16, l1)
        p += -p % 4                                      # radar_id count (4-aligned)
        if p + 4 > size:
            raise ValueError("truncated PlotBatch")
        (l2,) = _U32.unpack_from(buf, p)
        q = p + 4 + l2
        if q > size:
            raise ValueError("truncated PlotBatch")
        self.radar_id = str(buf[p + 4:q - 1 if l2 else q], "utf-8", "replace")
        q += -q % 4                                      # time_s count
        if q + 4 <= size:
            (n,) = _U32.unpack_from(buf, q)
            lay = _LAYOUTS.get((q & 7, n)) or _layout(q & 7, n)
            if q + lay.end <= size and lay.counts.unpack_from(buf, q) == lay.expect:
                self.n, self._f, self._u = n, q + lay.floats, q + lay.uints
                return
        self.n = None
        self._walk(buf, q)             # unequal lengths (or truncated: ValueError)

    def _walk(self, buf, pos):
        """Field-by-field parse of the six arrays: the lengths differ (equal ones matched a
        ``_Layout``) or the bytes are truncated (ValueError)."""
        self._offsets, self._lengths = {}, {}
        for name in FLOAT_COLUMNS + UINT_COLUMNS:
            size = 8 if name in FLOAT_COLUMNS else 4
            pos = _align(pos, 4)
            if pos + 4 > len(buf):
                raise ValueError("truncated PlotBatch")
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4
            if n:
                pos = _align(pos, size)
            if pos + n * size > len(buf):
                raise ValueError("truncated PlotBatch")
            self._offsets[name], self._lengths[name] = pos, n
            pos += n * size

    @property
    def frame_id(self) -> str:
        start, n = self._frame
        return str(self.raw[start:start + max(n - 1, 0)], "utf-8", "replace")

    @property
    def offsets(self) -> dict:
        try:
            return self._offsets
        except AttributeError:
            f, u, n = self._f, self._u, self.n
            step_f = 8 * n + 8 if n else 4          # empty arrays: no padding, counts back to back
            self._offsets = {name: f + k * step_f for k, name in enumerate(FLOAT_COLUMNS)}
            self._offsets.update({name: u + k * (4 * n + 4) for k, name in enumerate(UINT_COLUMNS)})
            return self._offsets

    @property
    def lengths(self) -> dict:
        try:
            return self._lengths
        except AttributeError:
            self._lengths = dict.fromkeys(FLOAT_COLUMNS + UINT_COLUMNS, self.n)
            return self._lengths

    @property
    def stamp_s(self) -> float:
        return self.sec + 1e-9 * self.nanosec

    def floats(self) -> np.ndarray:
        """time_s, range_m, azimuth_rad, altitude_m as one read-only (4, n) strided view
        (equal lengths only: ValueError otherwise)."""
        n = self.n
        if n is None:
            raise ValueError("arrays of unequal length")
        return np.ndarray((4, n), np.float64, self.raw, self._f, (8 * n + 8, 8))

    def uints(self) -> np.ndarray:
        """target_address, track_number as one read-only (2, n) strided view (equal lengths)."""
        n = self.n
        if n is None:
            raise ValueError("arrays of unequal length")
        return np.ndarray((2, n), np.uint32, self.raw, self._u, (4 * n + 4, 4))

    def column(self, name) -> np.ndarray:
        dtype = np.float64 if name in FLOAT_COLUMNS else np.uint32
        return np.frombuffer(self.raw, dtype=dtype, count=self.lengths[name], offset=self.offsets[name])

    def columns(self) -> dict:
        return {name: self.column(name) for name in FLOAT_COLUMNS + UINT_COLUMNS}

    def equal_lengths(self) -> bool:
        return self.n is not None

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

    def float_copy(self):
        """(bytearray copy of the batch, writable (4, n) strided view of its float64 rows in
        that copy): write the new values into the view, then ``bytes(copy)``. Equal lengths
        only. Cheaper than ``with_columns`` for a few plots: one copy, no ``tobytes`` or
        slice assignment per column."""
        n = self.n
        if n is None:
            raise ValueError("arrays of unequal length")
        out = bytearray(self.raw)
        return out, np.ndarray((4, n), np.float64, out, self._f, (8 * n + 8, 8))


_HEADER_CDR_LE = b"\x00\x01\x00\x00"


def encode_plot_batch(radar_id: str, sec: int, nanosec: int, frame_id: str, floats, uints) -> bytes:
    """CDR bytes of a PlotBatch (module docstring for the layout) from its header fields,
    ``floats`` (4, n) = time_s, range_m, azimuth_rad, altitude_m and ``uints`` (2, n) =
    target_address, track_number: byte for byte what serialising the message object gives.
    The six counts and their padding come from the cached layout the reader uses; the
    arrays are written through two strided views of the output."""
    floats = np.asarray(floats, dtype="<f8")
    uints = np.asarray(uints, dtype="<u4")
    n = floats.shape[1]
    if floats.shape != (4, n) or uints.shape != (2, n):
        raise ValueError("floats must be (4, n) and uints (2, n)")
    f_id = frame_id.encode("utf-8") + b"\x00"
    r_id = radar_id.encode("utf-8") + b"\x00"
    r_at = 16 + len(f_id)
    r_at += -r_at % 4
    q = r_at + 4 + len(r_id)
    q += -q % 4                                       # time_s count
    lay = _LAYOUTS.get((q & 7, n)) or _layout(q & 7, n)
    out = bytearray(q + lay.end)
    out[0:4] = _HEADER_CDR_LE
    _HEAD.pack_into(out, 4, int(sec), int(nanosec), len(f_id))
    out[16:16 + len(f_id)] = f_id
    _U32.pack_into(out, r_at, len(r_id))
    out[r_at + 4:r_at + 4 + len(r_id)] = r_id
    lay.counts.pack_into(out, q, *lay.expect)        # counts and zero padding (before the data)
    if n:
        np.ndarray((4, n), "<f8", out, q + lay.floats, (8 * n + 8, 8))[...] = floats
        np.ndarray((2, n), "<u4", out, q + lay.uints, (4 * n + 4, 4))[...] = uints
    return bytes(out)


def header_stamp_sec(raw: bytes) -> int:
    """``header.stamp.sec`` of any message whose first field is a std_msgs/Header, read
    from its CDR bytes without deserializing the message (the estimator's journal bound
    reads the stamp of every journaled TrackSmoothed: full deserialization of a network's
    hour cost minutes). Little- or big-endian by the encapsulation header."""
    if len(raw) < _ENCAPSULATION + 4:
        raise ValueError("CDR message too short for a header stamp")
    return struct.unpack_from("<i" if raw[1] & 1 else ">i", raw, _ENCAPSULATION)[0]
