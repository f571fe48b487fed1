"""ASTERIX data blocks and record layouts, decoded over many records at once.

A datagram (or a raw block file) is data blocks back to back; a block is

    CAT (1 byte) | LEN (2 bytes, big-endian, the whole block) | records...

and a record is an FSPEC followed by the items it announces, in the order of the
category's UAP (user application profile): FSPEC byte j, bits 8..2, say whether the items
of field reference numbers (FRN) 7j+1 .. 7j+7 are present, and bit 1 (FX) whether another
FSPEC byte follows. Item lengths come in five kinds (``Item``):

    fixed n       n bytes
    extended      a first part, then further parts while the last bit (FX) of a part is 1
    repetitive n  a count byte REP, then REP * n bytes
    explicit      a length byte (counting itself), then the rest
    compound      a primary FSPEC-like part (FX-chained bytes, 7 subfield bits each), then
                  the subfields it announces, each of one of these kinds

Only the lengths depend on the bytes, so the layout of a record — where each item starts —
is found with a fixed sequence of array operations per UAP item, for every record at
once (``layout``): the offset of item k is the offset of item k-1 plus its length, where
it is present. The records of one block follow each other, so blocks are walked as a
wavefront: the first record of every block, then the second of every block that has one,
and so on (one wave per record position; a UDP feed has a few records a block, a
recording like the Barcelona file one). A record whose layout fails (an FSPEC without an
end, an item the UAP does not define, items beyond the block's end) is counted by reason
and the rest of its block skipped, since its end and so the next record's start are
unknown; every record before it is kept.

Reads go through a copy of the data padded with zeros (``PAD``), so a gather past the end
of a bad record never leaves the array: the overrun is detected by comparing the record's
end with its block's end.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from radar_bias.io.asterix.errors import Rejects

PAD = 1024                         # zero bytes after the data: longer than any one gather
MAX_EXTENSIONS = 32                # parts of an extended item / FSPEC bytes read at most
FIXED, EXTENDED, REPETITIVE, EXPLICIT, COMPOUND = "fixed", "extended", "repetitive", "explicit", "compound"

_LAYOUT_CODES = ("ok", "fspec_without_end", "undefined_item", "record_overruns_block",
                 "bad_explicit_length", "empty_record")
OK, FSPEC_WITHOUT_END, UNDEFINED_ITEM, OVERRUN, BAD_EXPLICIT, EMPTY = range(6)


@dataclass(frozen=True)
class Item:
    """One UAP entry: ``name`` (e.g. "040"), its kind and sizes. ``size`` is the fixed
    length, the first part of an extended item or the element size of a repetitive one;
    ``ext`` the size of each further part of an extended item; ``subitems`` the
    subfields of a compound item (None for an undefined one)."""

    name: str
    kind: str = FIXED
    size: int = 1
    ext: int = 1
    subitems: tuple = ()
    parts: int = MAX_EXTENSIONS      # extended: at most this many parts (the last has no FX)


def fixed(name, n):
    return Item(name, FIXED, n)


def extended(name, first=1, ext=1, parts=MAX_EXTENSIONS):
    return Item(name, EXTENDED, first, ext, parts=parts)


def repetitive(name, n):
    return Item(name, REPETITIVE, n)


def explicit(name):
    return Item(name, EXPLICIT)


def compound(name, *subitems):
    return Item(name, COMPOUND, subitems=tuple(subitems))


@dataclass(frozen=True)
class Uap:
    """A category's record layout: ``items[frn - 1]`` (None where the FRN is spare)."""

    category: int
    edition: str
    items: tuple

    @property
    def fspec_bytes(self) -> int:
        return -(-len(self.items) // 7)

    def index(self, name: str) -> int:
        for k, it in enumerate(self.items):
            if it is not None and it.name == name:
                return k
        raise KeyError(name)


# ---------------------------------------------------------------------------------------
# block framing
@dataclass
class Blocks:
    """Data blocks found in a buffer: category, start of the block header, end (exclusive),
    and the datagram each came from (index into the caller's list)."""

    category: np.ndarray
    start: np.ndarray
    end: np.ndarray
    datagram: np.ndarray

    def __len__(self):
        return int(self.start.shape[0])

    def select(self, mask):
        return Blocks(self.category[mask], self.start[mask], self.end[mask], self.datagram[mask])


def frame_blocks(buf, datagram_bounds, rejects: Rejects) -> Blocks:
    """Split each datagram ``buf[a:b]`` of ``datagram_bounds`` into data blocks.

    A block length below 3 or past the datagram's end ends the walk of that datagram
    (counted ``bad_block_length`` / ``truncated_block``): its later bytes cannot be framed.
    The walk is one Python step per block (two byte reads), the only per-block loop of the
    reader; everything after it is array code."""
    cats, starts, ends, dgs = [], [], [], []
    mv = memoryview(buf)
    for d, (a, b) in enumerate(datagram_bounds):
        p = a
        while p < b:
            if b - p < 3:
                rejects.add("truncated_block")
                break
            n = (mv[p + 1] << 8) | mv[p + 2]
            if n < 3:
                rejects.add("bad_block_length")
                break
            if p + n > b:
                rejects.add("truncated_block")
                break
            cats.append(mv[p])
            starts.append(p)
            ends.append(p + n)
            dgs.append(d)
            p += n
    return Blocks(np.asarray(cats, np.uint8), np.asarray(starts, np.int64),
                  np.asarray(ends, np.int64), np.asarray(dgs, np.int64))


def padded(data) -> np.ndarray:
    """uint8 copy of ``data`` with ``PAD`` zero bytes after it (see module docstring)."""
    out = np.zeros(len(data) + PAD, np.uint8)
    out[:len(data)] = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data
    return out


# ---------------------------------------------------------------------------------------
# record layout
@dataclass
class Layout:
    """Where every record of one category lies: ``start``/``end`` in the buffer, the block
    it belongs to, its position in the block, and per UAP item ``offset[:, k]`` (-1 where
    absent). Rows are in input order (block, then position)."""

    uap: Uap
    start: np.ndarray
    end: np.ndarray
    block: np.ndarray
    position: np.ndarray
    offset: np.ndarray
    rejects: Rejects = field(default_factory=Rejects)

    def __len__(self):
        return int(self.start.shape[0])

    def present(self, name: str) -> np.ndarray:
        return self.offset[:, self.uap.index(name)] >= 0

    def at(self, name: str) -> np.ndarray:
        """Offsets of item ``name`` (-1 where absent)."""
        return self.offset[:, self.uap.index(name)]


def _chain_length(buf, cur, first, ext, active, last, parts=MAX_EXTENSIONS):
    """Length of an FX-chained field at ``cur``: ``first`` bytes, then ``ext`` more while
    the last byte read has its low bit set, ``parts`` parts at most (a last part without
    FX, as in CAT021 I271). Returns (length, ran_out): ran_out where the chain passes
    ``last`` (the end of the block) or MAX_EXTENSIONS parts."""
    top = buf.shape[0] - 1
    n = np.where(active, first, 0)
    pos = cur + first - 1
    cont = active & (buf[np.minimum(pos, top)] & 1).astype(bool) & (pos < last)
    ran_out = active & (pos >= last)
    for part in range(1, MAX_EXTENSIONS):
        if part >= parts or not cont.any():
            cont[:] = False
            break
        n = n + ext * cont
        pos = cur + n - 1
        beyond = cont & (pos >= last)
        ran_out |= beyond
        cont = cont & ~beyond & (buf[np.minimum(pos, top)] & 1).astype(bool)
    else:
        ran_out |= cont
    return n, ran_out


def _item_length(buf, item, cur, active, last, err):
    """Length of ``item`` at ``cur`` where ``active`` (0 elsewhere); sets ``err`` codes."""
    top = buf.shape[0] - 1
    kind = item.kind
    if kind == FIXED:
        return np.where(active, item.size, 0)
    if kind == EXTENDED:
        n, ran_out = _chain_length(buf, cur, item.size, item.ext, active, last, item.parts)
        err[ran_out & (err == OK)] = OVERRUN
        return n
    if kind == REPETITIVE:
        rep = buf[np.minimum(cur, top)].astype(np.int64)
        return np.where(active, 1 + rep * item.size, 0)
    if kind == EXPLICIT:
        n = buf[np.minimum(cur, top)].astype(np.int64)
        err[active & (n == 0) & (err == OK)] = BAD_EXPLICIT
        return np.where(active, np.maximum(n, 1), 0)
    # compound: primary part, then the announced subfields in order
    flen, ran_out = _chain_length(buf, cur, 1, 1, active, last)
    err[ran_out & (err == OK)] = OVERRUN
    total = flen.copy()
    nsub = len(item.subitems)
    j = 0
    while True:
        byte = j // 7
        in_part = active & (byte < flen)
        if not in_part.any():
            break
        bit = (buf[np.minimum(cur + byte, top)] >> (7 - j % 7)) & 1
        here = in_part & bit.astype(bool)
        if j >= nsub or item.subitems[j] is None:
            err[here & (err == OK)] = UNDEFINED_ITEM
        elif here.any():
            total = total + _item_length(buf, item.subitems[j], cur + total, here, last, err)
        j += 1
        if j % 7 == 0 and j >= 7 * MAX_EXTENSIONS:
            break
    return total


def _layout_wave(buf, uap, pos, last):
    """Layout of one record at each ``pos`` (block ends ``last``): (end, offsets, err)."""
    top = buf.shape[0] - 1
    n = pos.shape[0]
    err = np.zeros(n, np.int8)
    alive = np.ones(n, bool)
    flen, ran_out = _chain_length(buf, pos, 1, 1, alive, last)
    err[ran_out] = FSPEC_WITHOUT_END
    nitems = len(uap.items)
    # FSPEC longer than the UAP: an item the category does not define
    err[(flen > uap.fspec_bytes) & (err == OK)] = UNDEFINED_ITEM
    offsets = np.full((n, nitems), -1, np.int64)
    cur = pos + flen
    any_item = np.zeros(n, bool)
    fspec = [buf[np.minimum(pos + b, top)] for b in range(uap.fspec_bytes)]
    for k, item in enumerate(uap.items):
        byte = k // 7
        here = (flen > byte) & ((fspec[byte] >> (7 - k % 7)) & 1).astype(bool) & (err == OK)
        if item is None:
            err[here] = UNDEFINED_ITEM
            continue
        if not here.any():
            continue
        any_item |= here
        offsets[here, k] = cur[here]
        cur = cur + _item_length(buf, item, cur, here, last, err)
    # bits of a last FSPEC byte beyond the UAP's items (e.g. FRN 29-35 of a 28-item UAP)
    for k in range(nitems, 7 * uap.fspec_bytes):
        byte = k // 7
        here = (flen > byte) & ((fspec[byte] >> (7 - k % 7)) & 1).astype(bool) & (err == OK)
        err[here] = UNDEFINED_ITEM
    err[(err == OK) & ~any_item] = EMPTY      # an FSPEC announcing nothing (zero padding)
    err[(err == OK) & (cur > last)] = OVERRUN
    return cur, offsets, err


def layout(buf, blocks: Blocks, uap: Uap) -> Layout:
    """Layout of every record of ``blocks`` (all of ``uap.category``) in padded ``buf``."""
    rejects = Rejects()
    pos = blocks.start + 3
    last = blocks.end
    idx = np.arange(len(blocks))
    live = pos < last
    parts = []
    wave = 0
    while live.any():
        p, e, ix = pos[live], last[live], idx[live]
        end, offs, err = _layout_wave(buf, uap, p, e)
        good = err == OK
        if good.any():
            parts.append((p[good], end[good], ix[good], np.full(int(good.sum()), wave), offs[good]))
        for code in np.unique(err[~good]):
            rejects.add(_LAYOUT_CODES[code], int(np.count_nonzero(err == code)))
        nxt = np.where(good, end, e)          # a failed record ends its block's walk
        pos[live] = nxt
        live = pos < last
        wave += 1
    if not parts:
        z = np.zeros(0, np.int64)
        return Layout(uap, z, z.copy(), z.copy(), z.copy(), np.zeros((0, len(uap.items)), np.int64), rejects)
    start, end, block, position, offset = (np.concatenate(c) for c in zip(*parts))
    order = np.lexsort((position, block)) if len(parts) > 1 else slice(None)
    return Layout(uap, start[order], end[order], block[order], position[order], offset[order], rejects)


# ---------------------------------------------------------------------------------------
# reading item contents
def uint(buf, offsets, nbytes, mask=None):
    """Big-endian unsigned integers of ``nbytes`` at ``offsets`` (0 where ``mask`` is False
    or the offset is -1)."""
    top = buf.shape[0] - 1
    o = np.clip(offsets, 0, top - nbytes)
    v = buf[o].astype(np.int64)
    for k in range(1, nbytes):
        v = (v << 8) | buf[o + k]
    ok = offsets >= 0 if mask is None else mask & (offsets >= 0)
    return np.where(ok, v, 0)


def signed(value, bits):
    """Two's complement of ``bits``-bit unsigned values."""
    value = np.asarray(value, np.int64)
    return value - ((value >> (bits - 1)) & 1) * (1 << bits)


def subfield_offsets(buf, offsets, item: Item):
    """Offsets of each subfield of the compound ``item`` at ``offsets`` (-1 where the item
    or the subfield is absent): (n, len(item.subitems)) int64."""
    top = buf.shape[0] - 1
    n = offsets.shape[0]
    out = np.full((n, len(item.subitems)), -1, np.int64)
    active = offsets >= 0
    if not active.any():
        return out
    last = np.full(n, top, np.int64)
    err = np.zeros(n, np.int8)
    flen, _ = _chain_length(buf, offsets, 1, 1, active, last)
    cur = offsets + flen
    for j, sub in enumerate(item.subitems):
        byte = j // 7
        here = active & (byte < flen) & ((buf[np.clip(offsets + byte, 0, top)] >> (7 - j % 7)) & 1).astype(bool)
        if sub is None or not here.any():
            continue
        out[here, j] = cur[here]
        cur = cur + _item_length(buf, sub, cur, here, last, err)
    return out


def item_lengths(buf, lay: Layout) -> np.ndarray:
    """Byte length of every present item of every record ((n, items), 0 where absent):
    the next present item's offset (or the record's end) minus this one's."""
    off = lay.offset
    n, k = off.shape
    out = np.zeros((n, k), np.int64)
    nxt = lay.end.copy()
    for j in range(k - 1, -1, -1):
        here = off[:, j] >= 0
        out[here, j] = nxt[here] - off[here, j]
        nxt = np.where(here, off[:, j], nxt)
    return out


def write_block(category: int, records: bytes) -> bytes:
    """One data block of already encoded records."""
    n = 3 + len(records)
    if n > 0xFFFF:
        raise ValueError(f"data block of {n} bytes: at most 65535")
    return bytes((category, n >> 8, n & 0xFF)) + records


def write_blocks(category: int, records: bytes, record_end, max_bytes: int = 1400) -> list:
    """Records (back to back, ``record_end`` their end offsets) in data blocks of at most
    ``max_bytes`` each (a record larger than that in a block of its own)."""
    out, start, cut = [], 0, 0
    ends = [int(e) for e in record_end]
    for k, e in enumerate(ends):
        if e - cut + 3 > max_bytes and start < k:
            out.append(write_block(category, records[cut:ends[k - 1]]))
            cut, start = ends[k - 1], k
    if ends and ends[-1] > cut:
        out.append(write_block(category, records[cut:ends[-1]]))
    return out
