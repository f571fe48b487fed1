"""ASTERIX datagrams -> the contract's plot batches: time, units, sites and sectors.

``AsterixDecoder(sites, config).feed(datagrams)`` decodes datagrams (UDP payloads with
their arrival times, or a block file) and returns the ``OutBatch`` es that are complete;
``flush()`` returns the rest at the end of a stream. Per datagram chunk it frames the
blocks, decodes CAT034 (positions and sector crossings first, so that plots of the same
chunk can use them), CAT048 and, when asked, CAT021, all as arrays (``blocks``,
``cat048``, ``cat034``, ``cat021``); only the per-radar steps below loop in Python, once
per radar and chunk.

Time. I140 is the time of day (UTC, 1/128 s); the date comes from the datagram's arrival
time (pcap stamp or the receiving clock: the day that puts the record within 12 h of its
arrival) or from ``config.date`` (block files; a given date wins over the arrival clock,
which then serves only to recognise duplicated datagrams). Records of a radar are then unwrapped
in arrival order (each within 12 h of a local reference, the circular mean of the records
around it: a midnight rollover goes to the next day, a late record from before midnight
stays on its day, and corrupt times cannot move the others to another day). Each plot's time is its own
I140, never its arrival. A record whose time is more than ``max_time_jump_s`` from the
radar's last accepted time is rejected (``time_jump``), unless ``rebase_records``
consecutive records agree on the new time: the radar's clock really moved, and from the
last of them on its records are accepted again.

Units into the contract: rho (1/256 NM) x 1852 m, theta (360/2^16 deg) -> rad, flight level
(I090, 1/4 FL, validated only) x 30.48 m -> pressure altitude in ``altitude_m`` (NaN where
none), I220 -> ``target_address`` (0 where none), I161 -> ``track_number`` (0 where none).

Batches. Plots are held per radar in a reorder buffer (``reorder_s`` of data time: a
radar reports a plot when its extraction ends, up to ~0.5 s after its I140 in the
Barcelona recording; the buffer's clock is the third newest recent time, so that a corrupt
time cannot flush it) and leave it in time order, one PlotBatch per antenna sector: cut at
the times of the radar's CAT034 sector crossings and north markers where it sends them,
else where the plot azimuth enters the next of ``sectors_per_scan`` sectors. A plot that
arrives after its sector was sent (later than ``reorder_s``) is rejected ``late_plot``,
since the contract wants each radar's plots in time order. Records of report type 0 ("no
detection": a track's coasted position, not a measurement) are not plots (``no_detection``).

With ``keep_records`` every plot also keeps the bytes of its CAT048 record, and each
batch the radar's CAT034 blocks up to its end (``OutBatch.records``, ``.trailer``): what
``asterix_out`` re-sends with corrected values.
"""
from __future__ import annotations

import datetime as _dt
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from radar_bias.io.asterix import cat021, cat034, cat048
from radar_bias.io.asterix.blocks import frame_blocks, padded
from radar_bias.io.asterix.errors import AsterixError, Rejects
from radar_bias.io.asterix.pcap import Datagrams
from radar_bias.io.asterix.sites import SiteTable

NM = 1852.0
FT = 0.3048
FL_M = 100 * FT                   # one flight level: 100 ft = 30.48 m
DAY = 86400.0
TWO_PI = 2.0 * math.pi
FL_RANGE = (-15.0, 1500.0)        # I090 values outside are treated as corrupt


@dataclass
class DecoderConfig:
    date: str | None = None           # "YYYY-MM-DD": day of records without an arrival time
    sectors_per_scan: int = 8         # azimuth sectors when a radar sends no CAT034
    reorder_s: float = 1.0            # reorder buffer, data time [s]
    max_time_jump_s: float = 60.0
    rebase_records: int = 5
    dedup_window_s: float = 2.0       # identical payloads this close are one datagram [s]
    keep_records: bool = False
    keep_adsb: bool = False

    def validate(self):
        if self.date:
            day0(self.date)
        if not (1 <= int(self.sectors_per_scan) <= 256):
            raise AsterixError("sectors_per_scan must be 1..256")
        if not (self.reorder_s >= 0 and self.max_time_jump_s > 0 and self.rebase_records >= 1
                and self.dedup_window_s >= 0):
            raise AsterixError("reorder_s >= 0, max_time_jump_s > 0, rebase_records >= 1, dedup_window_s >= 0")
        return self


def day0(date: str) -> float:
    """UNIX time of 00:00 UTC of ``date`` (YYYY-MM-DD)."""
    try:
        d = _dt.date.fromisoformat(str(date))
    except ValueError:
        raise AsterixError(f"date {date!r}: expected YYYY-MM-DD") from None
    return float(_dt.datetime(d.year, d.month, d.day, tzinfo=_dt.timezone.utc).timestamp())


@dataclass
class OutBatch:
    """One PlotBatch's rows (contract arrays) plus what the reader knows beyond them."""

    radar_id: str
    sac: int
    sic: int
    time_s: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    altitude_m: np.ndarray
    target_address: np.ndarray
    track_number: np.ndarray
    typ: np.ndarray                       # I020 TYP per plot
    mode3a: np.ndarray                    # -1 where none
    rpd_nm: np.ndarray                    # I130 PSR-SSR range difference, NaN where none
    apd_deg: np.ndarray                   # I130 PSR-SSR azimuth difference
    records: bytes = b""                  # keep_records: the CAT048 records of the rows
    record_end: np.ndarray | None = None  # end offset of each row's record in ``records``
    trailer: bytes = b""                  # keep_records: CAT034 blocks up to this batch's end

    def __len__(self):
        return int(self.time_s.shape[0])

    @property
    def stamp_s(self) -> float:
        return float(self.time_s.max()) if len(self) else 0.0

    def arrays(self) -> dict:
        return {k: getattr(self, k) for k in ("time_s", "range_m", "azimuth_rad", "altitude_m",
                                              "target_address", "track_number")}


_ROW_FIELDS = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number",
               "typ", "mode3a", "rpd_nm", "apd_deg", "rec_start", "rec_len")


@dataclass
class RadarState:
    """One radar's time reference, reorder buffer and counters."""

    sac: int
    sic: int
    t_ref: float | None = None            # last accepted record time (UNIX s)
    newest: float = -math.inf
    recent: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sent_until: float = -math.inf         # newest time of a batch already returned
    pending: dict = field(default_factory=dict)
    blob: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    crossings: list = field(default_factory=list)      # CAT034 sector/north times (UNIX s)
    uses_cat034: bool = False
    trailer: list = field(default_factory=list)        # (time, block bytes)
    jump_run: list = field(default_factory=list)       # times of consecutive jump rejects
    records: int = 0
    plots: int = 0
    typ_counts: np.ndarray = field(default_factory=lambda: np.zeros(8, np.int64))
    rejects: Rejects = field(default_factory=Rejects)
    first_s: float = math.inf
    last_s: float = -math.inf
    rotation_s: list = field(default_factory=list)      # CAT034 I041 values
    north_s: list = field(default_factory=list)         # north marker times


class AsterixDecoder:
    def __init__(self, sites: SiteTable | None = None, config: DecoderConfig | None = None):
        self.sites = sites or SiteTable()
        self.config = (config or DecoderConfig()).validate()
        self.day0 = day0(self.config.date) if self.config.date else None
        self.rejects = Rejects()
        self.radars: dict = {}                 # (sac, sic) -> RadarState
        self._seen = {}                        # payload hash -> arrival time
        self._seen_order = deque()
        self.datagrams = 0
        self.blocks = 0
        self.category_records = {}             # category -> records decoded
        self.adsb = []                         # Cat021Records of each chunk (keep_adsb)
        self.service = []                      # Cat034Records of each chunk
        self.warnings = []

    # -----------------------------------------------------------------------------------
    def feed(self, datagrams) -> list:
        """Decode a chunk of datagrams (``Datagrams`` or a list of (payload, arrival_s))."""
        if not isinstance(datagrams, Datagrams):
            items = list(datagrams)
            bounds, pos = [], 0
            for payload, _ in items:
                bounds.append((pos, pos + len(payload)))
                pos += len(payload)
            datagrams = Datagrams(data=b"".join(p for p, _ in items), bounds=bounds,
                                  time_s=np.asarray([t if t is not None else np.nan for _, t in items], float))
        keep = self._dedup(datagrams)
        bounds = [b for b, k in zip(datagrams.bounds, keep) if k]
        arrival_of = np.asarray(datagrams.time_s, float)[np.asarray(keep, bool)] if len(keep) else np.zeros(0)
        self.datagrams += len(bounds)
        if not bounds:
            return []
        buf = padded(datagrams.data)
        blocks = frame_blocks(buf, bounds, self.rejects)
        self.blocks += len(blocks)
        known = np.isin(blocks.category, (48, 34) + ((21,) if self.config.keep_adsb else ()))
        self.rejects.add("unknown_category", int(np.count_nonzero(~known)))
        arrival = arrival_of[blocks.datagram] if len(blocks) else np.zeros(0)
        if self.day0 is None and not np.all(np.isfinite(arrival)):
            raise AsterixError("records without an arrival time (a block file): give the date "
                               "(--date YYYY-MM-DD, or the node's 'date' parameter)")
        sel34 = blocks.category == 34
        r34 = self._service(buf, blocks.select(sel34), np.flatnonzero(sel34)) if sel34.any() else None
        sel21 = blocks.category == 21
        if sel21.any() and self.config.keep_adsb:
            r = cat021.decode(buf, blocks.select(sel21))
            self.rejects.merge(r.layout.rejects)
            self.category_records[21] = self.category_records.get(21, 0) + len(r)
            self.adsb.append((r, arrival[sel21][r.layout.block] if len(r) else np.zeros(0)))
        sel48 = blocks.category == 48
        r48 = None
        if sel48.any():
            r48 = cat048.decode(buf, blocks.select(sel48))
            self.rejects.merge(r48.layout.rejects)
            self.category_records[48] = self.category_records.get(48, 0) + len(r48)
        return self._radars_chunk(buf, r48, np.flatnonzero(sel48), r34, arrival)

    def flush(self) -> list:
        """Every plot still held, as batches (end of the stream)."""
        out = []
        for st in self.radars.values():
            out += self._release(st, final=True)
        return out

    # -----------------------------------------------------------------------------------
    def _dedup(self, d: Datagrams) -> list:
        window = self.config.dedup_window_s
        keep = []
        for (a, b), t in zip(d.bounds, d.time_s):
            if not np.isfinite(t) or window <= 0:
                keep.append(True)
                continue
            key = hash(d.data[a:b])
            seen = self._seen.get(key)
            if seen is not None and abs(t - seen) <= window:
                self.rejects.add("duplicate_datagram")
                keep.append(False)
                continue
            self._seen[key] = t
            self._seen_order.append((t, key))
            keep.append(True)
        while self._seen_order and (len(self._seen_order) > 100_000
                                    or self._seen_order[0][0] < self._seen_order[-1][0] - window):
            t, key = self._seen_order.popleft()
            if self._seen.get(key) == t:
                del self._seen[key]
        return keep

    def _state(self, sac, sic) -> RadarState:
        st = self.radars.get((sac, sic))
        if st is None:
            st = self.radars[(sac, sic)] = RadarState(int(sac), int(sic))
        return st

    def _absolute(self, tod_s, arrival, ref):
        """UNIX times of times of day: nearest to the arrival where known, else unwrapped
        from ``ref`` (the radar's last time) or from the configured date."""
        tod_s = np.asarray(tod_s, float)
        out = np.empty_like(tod_s)
        # a given date wins over the arrival clock (a recording replayed today)
        have = np.isfinite(arrival) & (self.day0 is None)
        if have.any():
            a = arrival[have]
            t = np.floor(a / DAY) * DAY + tod_s[have]
            out[have] = t + DAY * np.round((a - t) / DAY)
        if (~have).any():
            rel = _unwrap_robust(tod_s[~have])
            # the whole chain on the day where its median is nearest the radar's last time
            # (or, first, on the given date)
            mid = float(np.median(rel))
            target = ref if ref is not None else self.day0 + (mid % DAY)
            shift = self.day0 + DAY * np.round((target - self.day0 - mid) / DAY)
            out[~have] = shift + rel
        return out

    # -----------------------------------------------------------------------------------
    def _service(self, buf, blocks, global_block):
        """CAT034: positions (I120) and rotation periods at once; the records with their
        global block index for the per-radar time step."""
        r = cat034.decode(buf, blocks)
        self.rejects.merge(r.layout.rejects)
        self.category_records[34] = self.category_records.get(34, 0) + len(r)
        if not len(r):
            return None
        self.service.append(r)
        for k in np.flatnonzero(np.isfinite(r.latitude_deg) & (r.sac >= 0)):
            msg = self.sites.check_position(r.sac[k], r.sic[k], r.height_m[k], r.latitude_deg[k],
                                            r.longitude_deg[k])
            if msg and msg not in self.warnings:
                self.warnings.append(msg)
        for k in np.flatnonzero((r.rotation_raw > 0) & (r.sac >= 0)):
            self._state(int(r.sac[k]), int(r.sic[k])).rotation_s.append(r.rotation_raw[k] * cat034.ROTATION_LSB_S)
        r.global_block = global_block[r.layout.block]
        return r

    def _radars_chunk(self, buf, r, global48, r34, arrival):
        """Per radar: one time step over its CAT048 and CAT034 records of the chunk in
        stream order (so that the time of day unwraps along the stream), then plots into
        the reorder buffer and sector crossings onto its list."""
        checks = ()
        fail = np.zeros(0, np.int8)
        keys48 = np.zeros(0, np.int64)
        if r is not None and len(r):
            # record-level checks, in this order (each record counted under its first failure)
            checks = (("no_time", ~r.has_time), ("time_out_of_range", r.tod_raw >= cat048.TOD_MODULUS),
                      ("no_position", ~r.has_polar), ("no_detection", r.typ == 0))
            fail = np.zeros(len(r), np.int8)
            for code, (_, bad) in enumerate(checks, start=1):
                fail[(fail == 0) & bad] = code
            keys48 = r.sac.astype(np.int64) * 256 + r.sic
            g48 = global48[r.layout.block]
        keys34 = np.zeros(0, np.int64)
        if r34 is not None:
            ok34 = (r34.sac >= 0) & (r34.tod_raw >= 0) & (r34.tod_raw < cat048.TOD_MODULUS)
            keys34 = np.where(ok34, r34.sac.astype(np.int64) * 256 + r34.sic, -1)
        out = []
        for key in np.unique(np.concatenate([keys48, keys34[keys34 >= 0]])):
            sac, sic = int(key) >> 8, int(key) & 0xFF
            st = self._state(sac, sic)
            rows = np.flatnonzero(keys48 == key)
            if len(rows):
                st.records += len(rows)
                typ = r.typ[rows]
                st.typ_counts += np.bincount(typ[typ >= 0], minlength=8)[:8]
                counts = np.bincount(fail[rows], minlength=len(checks) + 1)
                for code, (reason, _) in enumerate(checks, start=1):
                    st.rejects.add(reason, int(counts[code]))
                    self.rejects.add(reason, int(counts[code]))
                rows = rows[fail[rows] == 0]
            srows = np.flatnonzero(keys34 == key)
            if len(rows) and not self.sites.known(sac, sic):
                self.rejects.add("unknown_radar", len(rows))
                st.rejects.add("unknown_radar", len(rows))
                rows = rows[:0]
            # merged stream order: (block, position in block); CAT034 first on a tie
            seq = np.concatenate([g48[rows] * 65536 + r.layout.position[rows] if len(rows) else np.zeros(0, np.int64),
                                  r34.global_block[srows] * 65536 + r34.layout.position[srows] if len(srows)
                                  else np.zeros(0, np.int64)])
            if not len(seq):
                continue
            tod = np.concatenate([r.tod_raw[rows] if len(rows) else np.zeros(0), r34.tod_raw[srows]
                                  if len(srows) else np.zeros(0)]) / 128.0
            arr = np.concatenate([arrival[g48[rows]] if len(rows) else np.zeros(0),
                                  arrival[r34.global_block[srows]] if len(srows) else np.zeros(0)])
            order = np.argsort(seq, kind="stable")
            t = np.empty(len(seq))
            t[order] = self._absolute(tod[order], arr[order], st.t_ref)
            keep = np.empty(len(seq), bool)
            keep[order] = self._time_checks(st, t[order])
            n48 = len(rows)
            bad48 = int(np.count_nonzero(~keep[:n48]))
            st.rejects.add("time_jump", bad48)
            self.rejects.add("time_jump", bad48)
            self._crossings(st, r34, srows[keep[n48:]], t[n48:][keep[n48:]], buf) if len(srows) else None
            if n48:
                self._accept(st, r, rows[keep[:n48]], t[:n48][keep[:n48]], buf)
            if st.pending:
                out += self._release(st, final=False)
        return out

    def _crossings(self, st, r34, rows, t, buf):
        for k, tk in zip(rows, t):       # a few per second and radar: plain Python is enough
            if r34.message_type[k] in (cat034.NORTH_MARKER, cat034.SECTOR_CROSSING):
                st.uses_cat034 = True
                st.crossings.append(float(tk))
                if r34.message_type[k] == cat034.NORTH_MARKER:
                    st.north_s.append(float(tk))
            if self.config.keep_records:
                rec = bytes(buf[r34.layout.start[k]:r34.layout.end[k]])
                n = 3 + len(rec)
                st.trailer.append((float(tk), bytes((34, n >> 8, n & 0xFF)) + rec))

    def _accept(self, st: RadarState, r, rows, t, buf):
        cfg = self.config
        if not len(rows):
            return
        late = t < st.sent_until
        if late.any():
            st.rejects.add("late_plot", int(late.sum()))
            self.rejects.add("late_plot", int(late.sum()))
            rows, t = rows[~late], t[~late]
        # the data time the reorder buffer releases up to: the third newest of the last
        # times seen, so that one or two corrupt times cannot flush it early
        st.recent = np.sort(np.concatenate([st.recent, t[-32:]]))[-32:]
        st.newest = float(st.recent[-3]) if len(st.recent) >= 3 else float(st.recent[0])
        st.first_s = min(st.first_s, float(t.min()))
        st.last_s = max(st.last_s, float(t.max()))
        typ = r.typ[rows]
        fl = r.fl_raw[rows] * cat048.FL_LSB
        has_fl = r.fl_raw[rows] > -(1 << 20)
        valid = has_fl & (r.fl_flags[rows] == 0)
        in_range = (fl >= FL_RANGE[0]) & (fl <= FL_RANGE[1])
        self.rejects.add("flight_level_not_validated", int(np.count_nonzero(has_fl & ~valid)))
        self.rejects.add("flight_level_out_of_range", int(np.count_nonzero(valid & ~in_range)))
        new = {
            "time_s": t,
            "range_m": r.rho_raw[rows] * (cat048.RHO_LSB_NM * NM),
            "azimuth_rad": r.theta_raw[rows] * (TWO_PI / 65536.0),
            "altitude_m": np.where(valid & in_range, fl * FL_M, np.nan),
            "target_address": np.maximum(r.address[rows], 0).astype(np.uint32),
            "track_number": np.maximum(r.track_number[rows], 0).astype(np.uint32),
            "typ": typ.astype(np.int8),
            "mode3a": r.mode3a[rows].astype(np.int32),
            "rpd_nm": r.rpd[rows] * cat048.RHO_LSB_NM,
            "apd_deg": r.apd[rows] * cat048.APD_LSB_DEG,
        }
        if cfg.keep_records:
            start, end = r.layout.start[rows], r.layout.end[rows]
            lens = end - start
            new["rec_start"] = len(st.blob) + np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
            new["rec_len"] = lens
            st.blob = np.concatenate([st.blob, buf[_ragged(start, lens)]])
        else:
            new["rec_start"] = np.zeros(len(rows), np.int64)
            new["rec_len"] = np.zeros(len(rows), np.int64)
        if st.pending:
            st.pending = {k: np.concatenate([st.pending[k], new[k]]) for k in _ROW_FIELDS}
        else:
            st.pending = new
        st.plots += len(rows)

    def _time_checks(self, st: RadarState, t) -> np.ndarray:
        """Which records' times are consistent with the radar's recent ones (module
        docstring); updates ``st.t_ref``. Vectorised unless a jump is found."""
        jump = self.config.max_time_jump_s
        # a radar's first records: the median of the first few is the reference (one
        # corrupt time first must not become it)
        ref = st.t_ref if st.t_ref is not None else float(np.median(t[:2 * self.config.rebase_records + 1]))
        steps = np.abs(np.diff(np.concatenate([[ref], t])))
        if not st.jump_run and np.all(steps <= jump):
            st.t_ref = float(t[-1])
            return np.ones(len(t), bool)
        keep = np.zeros(len(t), bool)
        for i, ti in enumerate(t):
            if abs(ti - ref) <= jump:
                keep[i] = True
                ref = ti
                st.jump_run = []
                continue
            run = st.jump_run
            if run and abs(ti - run[-1]) > jump:
                run.clear()
            run.append(ti)
            if len(run) >= self.config.rebase_records:      # the clock really moved
                keep[i] = True
                ref = ti
                run.clear()
                st.sent_until = -math.inf
        st.t_ref = float(ref)
        return keep

    # -----------------------------------------------------------------------------------
    def _release(self, st: RadarState, final: bool) -> list:
        p = st.pending
        if not p or not len(p["time_s"]):
            return self._trailer_only(st, final)
        order = np.argsort(p["time_s"], kind="stable")
        p = {k: v[order] for k, v in p.items()}
        t = p["time_s"]
        n = len(t)
        if st.uses_cat034:
            cross = np.asarray(sorted(st.crossings))
            cuts = np.searchsorted(t, cross, side="left")
            bound_t = cross
        else:
            width = TWO_PI / self.config.sectors_per_scan
            sector = np.floor(p["azimuth_rad"] / width).astype(np.int64)
            s = self.config.sectors_per_scan
            wraps = np.cumsum(np.concatenate([[0], (np.diff(sector) < -s // 2).astype(np.int64)]))
            unwrapped = np.maximum.accumulate(sector + s * wraps)
            cuts = np.flatnonzero(np.diff(unwrapped)) + 1
            bound_t = t[cuts]
        limit = st.newest - self.config.reorder_s
        edges = []
        for c, bt in zip(cuts, bound_t):
            if c <= 0 or (edges and c <= edges[-1][0]):
                continue
            if c > n:
                break
            if not final and bt > limit:
                break
            edges.append((int(c), float(bt)))
        if final:
            if not edges or edges[-1][0] < n:
                edges.append((n, math.inf))
        out, a = [], 0
        for c, bt in edges:
            if c > a:
                out.append(self._batch(st, p, a, c, bt))
            a = c
        if a:
            st.pending = {k: v[a:] for k, v in p.items()}
            st.sent_until = max(st.sent_until, float(t[a - 1]))
            last_bound = edges[-1][1]
            if st.uses_cat034 and math.isfinite(last_bound):
                st.crossings = [x for x in st.crossings if x > last_bound]
        else:
            st.pending = p
        if self.config.keep_records and a:
            self._compact_blob(st)
        return out

    def _trailer_only(self, st, final):
        if not (final and st.trailer and self.config.keep_records):
            return []
        e = lambda dt: np.zeros(0, dt)      # noqa: E731
        b = OutBatch(default_site_id(self.sites, st), st.sac, st.sic, e(float), e(float), e(float), e(float),
                     e(np.uint32), e(np.uint32), e(np.int8), e(np.int32), e(float), e(float),
                     b"", e(np.uint32), b"".join(x for _, x in st.trailer))
        st.trailer = []
        return [b]

    def _batch(self, st, p, a, c, bound_t) -> OutBatch:
        s = slice(a, c)
        records, record_end, trailer = b"", None, b""
        if self.config.keep_records:
            lens = p["rec_len"][s]
            records = st.blob[_ragged(p["rec_start"][s], lens)].tobytes()
            record_end = np.cumsum(lens).astype(np.uint32)
            cut = [x for x in st.trailer if x[0] <= bound_t]
            st.trailer = [x for x in st.trailer if x[0] > bound_t]
            trailer = b"".join(x for _, x in cut)
        return OutBatch(default_site_id(self.sites, st), st.sac, st.sic,
                        *(p[k][s] for k in _ROW_FIELDS[:10]), records=records,
                        record_end=record_end, trailer=trailer)

    def _compact_blob(self, st):
        p = st.pending
        if not len(p["time_s"]):
            st.blob = np.zeros(0, np.uint8)
            return
        lens = p["rec_len"]
        st.blob = st.blob[_ragged(p["rec_start"], lens)]
        p["rec_start"] = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)

    # -----------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Per radar: records, plots, report types (of every CAT048 record, type 0
        included), time span, rejects; and the totals."""
        radars = {}
        for (sac, sic), st in sorted(self.radars.items()):
            e = self.sites.entry(sac, sic)
            radars[default_site_id(self.sites, st)] = {
                "sac": sac, "sic": sic, "records": st.records, "plots": st.plots,
                "report_types": {cat048.TYP_NAMES[k]: int(v) for k, v in enumerate(st.typ_counts) if v},
                "first_s": st.first_s if st.plots else None, "last_s": st.last_s if st.plots else None,
                "rotation_period_s": float(np.median(st.rotation_s)) if st.rotation_s else None,
                "north_marker_period_s": float(np.median(np.diff(st.north_s))) if len(st.north_s) > 1 else None,
                "rejected": dict(st.rejects), "site": bool(e is not None and e.has_position),
                "position_source": e.position_source if e is not None and e.has_position else None,
            }
        return {"datagrams": self.datagrams, "blocks": self.blocks, "records": dict(self.category_records),
                "rejected": dict(self.rejects), "radars": radars, "warnings": list(self.warnings + self.sites.warnings)}


def _unwrap_robust(tod, window: int = 31) -> np.ndarray:
    """Times of day (s) of one radar in stream order, unwrapped across midnights.

    Each record goes to the day that puts it nearest a local reference: the circular mean
    of the ``window`` records around it (unit vectors of the time of day as an angle),
    unwrapped along the stream. A plain chained unwrap (each record within 12 h of the one
    before) is moved a whole day by two corrupt times in a row; the windowed mean moves by
    at most ~1/window of a turn per corrupt record, so it never jumps."""
    tod = np.asarray(tod, float)
    n = len(tod)
    if n == 0:
        return tod
    ang = tod * (2 * np.pi / DAY)
    half = window // 2
    cs = np.concatenate([[0.0], np.cumsum(np.cos(ang))])
    sn = np.concatenate([[0.0], np.cumsum(np.sin(ang))])
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    ref = np.unwrap(np.arctan2(sn[hi] - sn[lo], cs[hi] - cs[lo])) * (DAY / (2 * np.pi))
    return tod + DAY * np.round((ref - tod) / DAY)


def default_site_id(sites: SiteTable, st: RadarState) -> str:
    e = sites.entry(st.sac, st.sic)
    return e.radar_id if e is not None else f"S{st.sac}_{st.sic}"


def _ragged(starts, lens) -> np.ndarray:
    """Indices of the concatenated ranges [starts[k], starts[k] + lens[k])."""
    lens = np.asarray(lens, np.int64)
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    offs = np.concatenate([[0], np.cumsum(lens)[:-1]])
    return np.repeat(np.asarray(starts, np.int64) - offs, lens) + np.arange(total)


def scan_period_s(time_s, address, min_pairs: int = 20) -> float | None:
    """The scan period shown by the data: the median interval between successive plots of
    one Mode S address, among intervals below 30 s (None when too few)."""
    time_s, address = np.asarray(time_s, float), np.asarray(address)
    sel = address > 0
    if sel.sum() < min_pairs:
        return None
    order = np.lexsort((time_s[sel], address[sel]))
    a, t = address[sel][order], time_s[sel][order]
    same = a[1:] == a[:-1]
    dt = np.diff(t)[same]
    dt = dt[(dt > 0.5) & (dt < 30.0)]
    if len(dt) < min_pairs:
        return None
    # the shortest common interval: plots on successive scans (misses give multiples)
    med = float(np.median(dt))
    near = dt[np.abs(dt - med) < 0.25 * med]
    return float(np.median(near)) if len(near) else med
