"""Per-radar plot -> track association, all radars batched together.

Tracks never mix radars, but the tracks of all radars are held in one set of arrays with
a radar column, so that one numpy operation per chunk serves every radar (the cost per
call of numpy dominates at a few plots per call). Plots are processed in common time
chunks ``[k c, (k+1) c)`` with ``c = min scan period / chunks_per_scan`` (so each aircraft
gives at most one plot per radar per chunk); in each chunk:

1. Track maintenance. A confirmed track is deleted when it has had no plot for
   ``max_missed_scans + 0.5`` scans; a tentative track is deleted when N scans have passed
   since its first plot without M hits (M-of-N confirmation).
2. Address association. A plot with a Mode S address goes to the live track of its radar
   carrying that address (sorted-array lookup on radar << 32 | address), or starts one.
3. Kinematic association of the other plots (no address): every live track not yet updated
   in this chunk is predicted to the chunk's mid time; a KD-tree over the plots' horizontal
   positions (with radar index x 1e9 as a third coordinate, so only plots of the track's
   own radar are found) (``scipy.spatial.cKDTree.query_ball_point``) finds candidate plots within a
   radius covering the gate, so the work grows with the number of tracks, not with its
   square (a sparse chunk, under ``BRUTE_FORCE_PAIRS`` track-plot pairs, takes the same
   pairs from a dense distance matrix: building a tree costs more there). For each candidate pair the track is predicted to the plot's own time and the
   EKF innovation gives d^2 = nu' S^-1 nu; where a plot falls outside that gate, the
   prediction with process noise x ``gate_q_scale`` is tried instead (a manoeuvre gate:
   the plot is then taken, and the update made, with the wider prediction, which is how a
   turn onset is caught before the adaptive q has reacted; a track without address that
   takes its plot this way after missing a scan continues under a new track id,
   ``break_doubtful``, because the wide gate of a coast may have caught another aircraft).
   Pairs with d^2 < gate_chi2 enter a global
   nearest neighbour assignment with cost d^2 + ln det S (negative log-likelihood up to a
   constant), solved by ``scipy.optimize.linear_sum_assignment`` on each connected
   component of the gating graph (components of one pair are taken directly).
4. Batched EKF update of every assigned track (``tracking.update``), all tracks of the
   chunk in one numpy operation.
5. Unassigned plots start tentative tracks (one-point initiation, zero velocity with a wide
   prior).
6. Confirmation: a tentative track with >= M hits is confirmed if its speed is within
   [min_speed_mps, max_speed_mps] (clutter rejection: random false plots rarely make M
   hits inside the gates, and stationary clutter never moves fast enough).

A chunk is processed once every radar heard so far has sent a plot past its end, or once
the newest plot is ``max_latency_s`` past its end (a silent radar must not stall the
others); plots that arrive for an already processed chunk are rejected as out_of_order.

Track ids are global integers from a ``TrackIdSource``; plots keep the id of the
track they were assigned to even while it is tentative; the chain maps ids that never
confirmed to -1.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from radar_bias.model.types import PlotTable, RadarSite
from radar_bias.model import work
from radar_bias.tracking.ekf import (STATE_DIM, MultiRadarModel, adapt_q_scale, axis_noise, innovation,
                                      inv3, predict, predict_position_cov, update)


# below this many (track, plot) candidates a chunk's pre-gate is a dense distance matrix
BRUTE_FORCE_PAIRS = 20000


class TrackIdSource:
    """Globally unique track ids across the radars of one chain: start, start + step, ...
    (shard k of N association shards takes start k, step N: unique across the shards)."""

    def __init__(self, start: int = 0, step: int = 1):
        self.next_id, self.step = int(start), int(step)

    def take(self, n: int) -> np.ndarray:
        ids = self.next_id + self.step * np.arange(n, dtype=np.int64)
        self.next_id += self.step * n
        return ids


def assign_global_nearest(track_idx, plot_idx, cost, max_dense: int = 150):
    """Global nearest neighbour over a sparse gating graph.

    Inputs: candidate pairs (track_idx[k], plot_idx[k]) with cost[k]. Returns the indices k
    of the chosen pairs: a matching in which every track and every plot is used at most
    once, of largest size and, among those, of least total cost (pairs outside the gate
    get a prohibitive cost in ``linear_sum_assignment`` and are dropped from the answer).

    The problem separates over the connected components of the bipartite gating graph.
    Pairs whose track and plot are in no other pair are taken directly (the usual case);
    all the remaining, conflicting pairs are solved by one ``linear_sum_assignment`` over
    their tracks x plots (exact, since the problem separates), or per connected component
    when that matrix would exceed ``max_dense`` squared (dense traffic), so the cost stays
    bounded by the size of the largest cluster, not by the traffic.
    """
    n = len(cost)
    if n == 0:
        return np.zeros(0, np.int64)
    per_track = np.bincount(track_idx)[track_idx]
    per_plot = np.bincount(plot_idx)[plot_idx]
    alone = (per_track == 1) & (per_plot == 1)
    rest = np.flatnonzero(~alone)
    if len(rest) == 0:
        return np.arange(n, dtype=np.int64)
    chosen = [np.flatnonzero(alone)]
    ut, ti = np.unique(track_idx[rest], return_inverse=True)
    up, pi = np.unique(plot_idx[rest], return_inverse=True)
    if len(ut) * len(up) <= max_dense * max_dense:
        groups = [np.arange(len(rest))]
    else:
        nt, npl = len(ut), len(up)
        graph = coo_matrix((np.ones(len(rest)), (ti, nt + pi)), shape=(nt + npl, nt + npl))
        _, label = connected_components(graph, directed=False)
        comp = label[ti]
        order = np.argsort(comp, kind="stable")
        groups = np.split(order, np.flatnonzero(np.diff(comp[order])) + 1)
    big = 1.0e9
    for group in groups:                    # loop over clusters of conflicting pairs
        gt, lt = np.unique(ti[group], return_inverse=True)
        gp, lp = np.unique(pi[group], return_inverse=True)
        mat = np.full((len(gt), len(gp)), big)
        mat[lt, lp] = cost[rest[group]]
        pair_of = np.full((len(gt), len(gp)), -1, np.int64)
        pair_of[lt, lp] = rest[group]
        rows, cols = linear_sum_assignment(mat)
        ok = mat[rows, cols] < big
        chosen.append(pair_of[rows[ok], cols[ok]])
    return np.concatenate(chosen).astype(np.int64)


_TRACK_FIELDS = ("track_id", "radar", "x", "p", "t_last", "t_start", "hits", "confirmed", "address",
                 "nis_avg", "q_scale")


class MultiRadarTracker:
    """Tracks of every radar of a chain; see the module docstring for the algorithm."""

    def __init__(self, sites, frame, config, ids: TrackIdSource | None = None):
        self.sites = list(sites)
        self.config = config
        self.params = config.filter_params()
        self.model = MultiRadarModel(self.sites, frame, self.params)
        self.ids = ids or TrackIdSource()
        self.chunk_s = float(np.min(self.model.scan_period)) / config.chunks_per_scan
        self._pending = []                         # (plots, z, r_cov, pos) not yet processed
        self._radar_newest = np.full(len(self.sites), -np.inf)
        self._last_chunk = -np.inf
        n = 0
        self.track_id = np.zeros(n, np.int64)
        self.radar = np.zeros(n, np.int64)
        self.x = np.zeros((n, STATE_DIM))
        self.p = np.zeros((n, STATE_DIM, STATE_DIM))
        self.t_last = np.zeros(n)
        self.t_start = np.zeros(n)
        self.hits = np.zeros(n, np.int64)
        self.confirmed = np.zeros(n, bool)
        self.address = np.zeros(n, np.int64)      # radar << 32 | Mode S address, 0 = none
        self.nis_avg = np.zeros(n)
        self.q_scale = np.ones(n)
        # confirmed tracks already deleted: (id, last time), kept while inside the window
        self._retired_ids = np.zeros(0, np.int64)
        self._retired_last = np.zeros(0)
        self._knn = 4                              # neighbours asked of the KD-tree (grows if needed)
        self._axis_q = axis_noise(self.params)[0]  # spectral density per axis at q_scale 1
        self.n_broken = 0                          # tracks continued under a new id (_break_doubtful)

    # ------------------------------------------------------------------ bookkeeping
    def pending_plots(self) -> int:
        return int(sum(len(p[0]) for p in self._pending))

    def processed_until(self) -> float:
        """Data time up to which every chunk is processed ((last chunk + 1) c; -inf before
        the first): a plot older than this is rejected as out_of_order."""
        return (self._last_chunk + 1.0) * self.chunk_s

    def live_tracks(self) -> int:
        return len(self.track_id)

    def confirmed_ids(self) -> np.ndarray:
        return np.concatenate([self._retired_ids, self.track_id[self.confirmed]])

    def forget_before(self, cutoff: float) -> None:
        keep = self._retired_last >= cutoff
        self._retired_ids, self._retired_last = self._retired_ids[keep], self._retired_last[keep]

    def _keep_tracks(self, keep):
        gone = ~keep & self.confirmed
        self._retired_ids = np.concatenate([self._retired_ids, self.track_id[gone]])
        self._retired_last = np.concatenate([self._retired_last, self.t_last[gone]])
        for name in _TRACK_FIELDS:
            setattr(self, name, getattr(self, name)[keep])

    def _append_tracks(self, x, p, t, radar, address):
        n = len(t)
        new = dict(track_id=self.ids.take(n), radar=radar, x=x, p=p, t_last=t, t_start=t,
                   hits=np.ones(n, np.int64), confirmed=np.zeros(n, bool), address=address,
                   nis_avg=np.ones(n), q_scale=np.ones(n))
        for name in _TRACK_FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name), new[name]]))
        return new["track_id"]

    # ------------------------------------------------------------------ input
    def add(self, plots: PlotTable):
        """Queue plots (each radar's in time order) and process every chunk now complete.

        Returns a list of (plots, track_id, filtered_enu, rejected counts) per processed chunk.
        """
        out = []
        if len(plots):
            chunk = np.floor(plots.time_s / self.chunk_s)
            late = chunk <= self._last_chunk
            if late.any():
                out.append((PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3)),
                            {"out_of_order": int(late.sum())}))
                plots = plots.select(~late)
        if len(plots):
            radar = plots.radar.astype(np.int64)
            z, r_cov = self.model.measurement(plots.range_m, plots.azimuth_rad, plots.altitude_m, radar)
            pos = self.model.plot_positions(z, radar)
            reachable = np.all(np.isfinite(pos), axis=1)
            if not reachable.all():
                out.append((PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3)),
                            {"unreachable_altitude": int((~reachable).sum())}))
                plots, z, r_cov, pos, radar = (plots.select(reachable), z[reachable], r_cov[reachable],
                                               pos[reachable], radar[reachable])
            np.maximum.at(self._radar_newest, radar, plots.time_s)
            self._pending.append((plots, z, r_cov, pos))
        heard = np.isfinite(self._radar_newest)
        if not heard.any():
            return out
        # chunks ending at or before `ready_until` are complete
        ready_until = max(np.min(self._radar_newest[heard]),
                          np.max(self._radar_newest[heard]) - self.config.max_latency_s)
        return out + self._process_until(np.floor(ready_until / self.chunk_s))

    def flush(self):
        """Process every pending plot (the last, possibly incomplete, chunks too)."""
        return self._process_until(np.inf)

    def _process_until(self, end_chunk):
        """Process pending chunks with index < end_chunk, in time order. Returns one
        (plots, track_id, filtered_enu, counts) for all of them."""
        if not self._pending:
            return []
        plots = PlotTable.concat([q[0] for q in self._pending])
        if len(plots) == 0:
            self._pending = []
            return []
        z = np.concatenate([q[1] for q in self._pending])
        r_cov = np.concatenate([q[2] for q in self._pending])
        pos = np.concatenate([q[3] for q in self._pending])
        chunk = np.floor(plots.time_s / self.chunk_s)
        done = chunk < end_chunk
        rest = np.flatnonzero(~done)
        self._pending = [(plots.select(rest), z[rest], r_cov[rest], pos[rest])] if len(rest) else []
        if not done.any():
            return []
        idx = np.flatnonzero(done)
        idx = idx[np.lexsort((plots.time_s[idx], chunk[idx]))]
        # sorted once; every chunk is then a contiguous slice (views, no copies)
        plots, z, r_cov, pos, chunk = plots.select(idx), z[idx], r_cov[idx], pos[idx], chunk[idx]
        t = plots.time_s
        radar = plots.radar.astype(np.int64)
        raw = plots.target_address if self.config.use_address else np.zeros(len(idx), np.uint32)
        address = np.where(raw != 0, (radar << 32) | raw.astype(np.int64), 0)
        track_of_plot = np.full(len(idx), -1, np.int64)
        filtered = pos.copy()
        counts = {}
        bounds = np.r_[0, np.flatnonzero(np.diff(chunk)) + 1, len(idx)]
        # what depends on the plots alone is computed once for all the chunks (the count of
        # numpy calls per chunk is the cost at a few dozen plots a chunk):
        # a plot whose address an earlier plot of its chunk carries is a duplicate ...
        duplicate = np.zeros(len(idx), bool)
        has = np.flatnonzero(address != 0)
        if len(has):
            key = has[np.lexsort((has, address[has], chunk[has]))]       # by chunk, address, position
            again = (chunk[key][1:] == chunk[key][:-1]) & (address[key][1:] == address[key][:-1])
            duplicate[key[1:][again]] = True
        # ... the measurement variance bounding each plot's gate radius ...
        plot_var = self.model.range_var[radar] + z[:, 0] ** 2 * self.model.azimuth_var[radar]
        # ... and the one-point initiation a plot that starts a track gets (row by row the same
        # numbers as per chunk)
        x0, p0 = self.model.initial_state(pos, radar, r_cov)
        for lo, hi in zip(bounds[:-1], bounds[1:]):          # loop over chunks
            work.tick()
            sl = slice(lo, hi)
            dup = self._process_chunk(t[sl], radar[sl], z[sl], r_cov[sl], pos[sl], address[sl],
                                      track_of_plot[sl], filtered[sl], duplicate[sl], plot_var[sl],
                                      x0[sl], p0[sl])
            if dup:
                counts["duplicate_address"] = counts.get("duplicate_address", 0) + dup
        self._last_chunk = chunk[-1]
        return [(plots, track_of_plot, filtered, counts)]

    # ------------------------------------------------------------------ one chunk
    def _gate(self, ti, pj, t, radar, z, r_cov, q_scales):
        """Innovation of plot pj against track ti predicted to the plot's time, for each
        process-noise factor in ``q_scales`` (arrays over the pairs).

        Only the position block of the prediction is formed (H acts on position):
            S(q) = Hp (A + dt (B + B') + dt^2 C) Hp' + R + q Hp diag(q_axis dt^3 / 3) Hp'
        Returns nu, Hp, and per factor (S^-1, d^2 = nu' S^-1 nu, ln det S).
        """
        dt = t[pj] - self.t_last[ti]
        x = self.x[ti]
        zp, hp = self.model.predict_measurement_pos(x[:, :3] + dt[:, None] * x[:, 3:], radar[pj])
        nu = innovation(z[pj], zp)
        hpt = np.swapaxes(hp, 1, 2)
        s_base = hp @ predict_position_cov(self.p[ti], dt) @ hpt + r_cov[pj]
        s_q = (hp * (self._axis_q * (dt ** 3 / 3.0)[:, None])[:, None, :]) @ hpt
        m = len(dt)
        s = np.concatenate([s_base + q[:, None, None] * s_q for q in q_scales])
        s_inv, det = inv3(s)
        nu2 = np.concatenate([nu] * len(q_scales))
        d2 = (nu2[:, None, :] @ s_inv @ nu2[:, :, None])[:, 0, 0]
        logdet = np.log(det)
        return nu, hp, [(s_inv[k * m:(k + 1) * m], d2[k * m:(k + 1) * m], logdet[k * m:(k + 1) * m])
                        for k in range(len(q_scales))]

    def _process_chunk(self, t, radar, z, r_cov, pos, address, track_of_plot, filtered, duplicate,
                       plot_var, x0, p0):
        """One chunk (arrays are views of the chunk's plots, in time order); fills
        track_of_plot and filtered in place and returns the number of duplicate-address plots.
        Precomputed per plot (``_process_until``): ``duplicate`` (an earlier plot of the chunk
        has its address), ``plot_var`` (range variance + range^2 azimuth variance) and the
        one-point initiation ``x0``, ``p0``."""
        cfg = self.config
        n = len(t)
        t0 = float(t[0])

        # 1. maintenance
        scan = self.model.scan_period[self.radar]
        age = t0 - np.where(self.confirmed, self.t_last, self.t_start)
        limit = np.where(self.confirmed, cfg.max_missed_scans + 0.5, cfg.confirm_n - 0.5) * scan
        gone = age > limit
        if gone.any():
            self._keep_tracks(~gone)

        assigned = np.full(n, -1, np.int64)       # index into live tracks
        has_addr = address != 0

        # 2. by address (a repeated address within the chunk: only its first plot)
        n_dup = 0
        if has_addr.any():
            n_dup = int(np.count_nonzero(duplicate))
            addr_plots = np.flatnonzero(has_addr & ~duplicate)
            tracked = np.flatnonzero(self.address != 0)
            if len(tracked):
                order = np.argsort(self.address[tracked])
                sorted_addr = self.address[tracked][order]
                k = np.minimum(np.searchsorted(sorted_addr, address[addr_plots]), len(sorted_addr) - 1)
                hit = sorted_addr[k] == address[addr_plots]
                assigned[addr_plots[hit]] = tracked[order][k[hit]]

        pairs = []          # (track idx, plot idx, q_scale used, nu, Hp, S^-1, d^2) to update
        by_addr = np.flatnonzero(assigned >= 0)
        ti_a = assigned[by_addr]

        # 3. kinematic, for plots without address
        free_plots = np.flatnonzero(~has_addr)
        cand_tracks = np.zeros(0, np.int64)
        if len(free_plots) and len(self.track_id):
            present = np.zeros(len(self.sites), bool)
            present[radar[free_plots]] = True
            cand = present[self.radar]
            cand[ti_a] = False
            cand_tracks = np.flatnonzero(cand)
        ti_k = pj_k = np.zeros(0, np.int64)
        if len(cand_tracks):
            ti_k, pj_k = self._candidates(cand_tracks, free_plots, t, radar, plot_var, pos)
        # one gate evaluation for the address pairs (normal q) and the kinematic candidates
        # (normal and manoeuvre q): the cost per call dominates at ~100 pairs a chunk
        na = len(by_addr)
        if na + len(ti_k):
            ti = np.concatenate([ti_a, ti_k])
            pj = np.concatenate([by_addr, pj_k])
            qs = self.q_scale[ti]
            qw = np.concatenate([qs[:na], np.maximum(qs[na:], cfg.gate_q_scale)])
            nu, hp, ((si_n, d2_n, ld_n), (si_w, d2_w, ld_w)) = self._gate(ti, pj, t, radar, z, r_cov, [qs, qw])
            if na:
                pairs.append((ti_a, by_addr, qs[:na], nu[:na], hp[:na], si_n[:na], d2_n[:na]))
            if len(ti_k):
                k = slice(na, None)
                ti, pj, qs, qw, nu, hp = ti[k], pj[k], qs[k], qw[k], nu[k], hp[k]
                si_n, d2_n, ld_n, si_w, d2_w, ld_w = si_n[k], d2_n[k], ld_n[k], si_w[k], d2_w[k], ld_w[k]
                # manoeuvre gate: a plot outside the normal gate but inside the gate of the
                # prediction with q x gate_q_scale is taken with that wider prediction
                wide = d2_n >= cfg.gate_chi2
                d2 = np.where(wide, d2_w, d2_n)
                ok = np.flatnonzero(d2 < cfg.gate_chi2)
                if len(ok):
                    cost = d2[ok] + np.where(wide, ld_w, ld_n)[ok]
                    sel = ok[assign_global_nearest(ti[ok], pj[ok], cost)]
                    w = wide[sel]
                    pairs.append((ti[sel], pj[sel], np.where(w, qw[sel], qs[sel]), nu[sel], hp[sel],
                                  np.where(w[:, None, None], si_w[sel], si_n[sel]), d2[sel]))
                    assigned[pj[sel]] = ti[sel]
                    if cfg.break_doubtful:
                        self._break_doubtful(ti[sel][w], t[pj[sel][w]])

        # 4. batched EKF update of every assigned track, all in one go
        if pairs:
            ct, cp, q_used, nu, hp, s_inv = (np.concatenate([pr[k] for pr in pairs]) for k in range(6))
            xp, pp = predict(self.x[ct], self.p[ct], t[cp] - self.t_last[ct], self.params, q_used)
            xu, pu, nis = update(xp, pp, nu, hp, r_cov[cp], s_inv)
            self.x[ct], self.p[ct] = xu, pu
            self.t_last[ct] = t[cp]
            self.hits[ct] += 1
            self.nis_avg[ct], self.q_scale[ct] = adapt_q_scale(self.nis_avg[ct], nis, self.params)
            filtered[cp] = xu[:, :3]

        ok = assigned >= 0
        track_of_plot[ok] = self.track_id[assigned[ok]]

        # 5. new tentative tracks from the remaining plots
        new = np.flatnonzero(~ok & ~duplicate)
        if len(new):
            track_of_plot[new] = self._append_tracks(x0[new], p0[new], t[new], radar[new], address[new])

        # 6. confirmation with the speed test (clutter rejection)
        tent = np.flatnonzero(~self.confirmed & (self.hits >= cfg.confirm_m))
        if len(tent):
            speed = np.hypot(self.x[tent, 3], self.x[tent, 4])
            self.confirmed[tent] = (speed >= cfg.min_speed_mps) & (speed <= cfg.max_speed_mps)
        return n_dup

    def _break_doubtful(self, tracks, t_plot):
        """Continue under a new track id every track without a Mode S address that took its
        plot only through the manoeuvre gate after missing at least one scan: the wide gate
        of a coasting track reaches kilometres, so the plot may be another aircraft (a
        primary track seduced by a neighbour, or by a new aircraft appearing where its own
        vanished). The filter state carries on; the cross-radar association rejoins the two
        pieces when both match the same aircraft, and keeps them apart when they do not."""
        scan = self.model.scan_period[self.radar[tracks]]
        doubt = tracks[(self.address[tracks] == 0) & (t_plot - self.t_last[tracks] > 1.5 * scan)]
        if len(doubt) == 0:
            return
        self.n_broken += len(doubt)
        old = doubt[self.confirmed[doubt]]
        self._retired_ids = np.concatenate([self._retired_ids, self.track_id[old]])
        self._retired_last = np.concatenate([self._retired_last, self.t_last[old]])
        self.track_id[doubt] = self.ids.take(len(doubt))

    def _candidates(self, cand_tracks, free_plots, t, radar, plot_var, pos):
        """KD-tree pre-gate: (track, plot) pairs whose horizontal distance at the chunk's
        mid time is within a radius covering the (manoeuvre) gate, same radar only."""
        cfg = self.config
        t_mid = 0.5 * (t[0] + t[-1])
        dtm = t_mid - self.t_last[cand_tracks]
        xc = self.x[cand_tracks]
        xm = xc[:, :2] + dtm[:, None] * xc[:, 3:5]
        pv = self.p[cand_tracks]
        var_pos = (pv[:, 0, 0] + pv[:, 1, 1] + dtm ** 2 * (pv[:, 3, 3] + pv[:, 4, 4])
                   + np.maximum(self.q_scale[cand_tracks], cfg.gate_q_scale) * cfg.q_horizontal
                   * np.abs(dtm) ** 3)
        rf = radar[free_plots]
        meas_var = np.max(plot_var[free_plots])
        radius = (np.sqrt(cfg.gate_chi2 * (var_pos + meas_var)) + cfg.max_speed_mps * (t[-1] - t[0]) + 1.0)
        if len(cand_tracks) * len(free_plots) <= BRUTE_FORCE_PAIRS:
            # a sparse chunk: every (track, plot) distance is cheaper than building a tree;
            # same pairs, in the tree's order (by track, then by distance)
            d2 = ((xm[:, None, 0] - pos[free_plots, 0][None, :]) ** 2
                  + (xm[:, None, 1] - pos[free_plots, 1][None, :]) ** 2)
            d2[self.radar[cand_tracks][:, None] != rf[None, :]] = np.inf
            row, col = np.nonzero(np.sqrt(d2) <= radius[:, None])
            order = np.lexsort((d2[row, col], row))
            return cand_tracks[row[order]], free_plots[col[order]]
        tree = cKDTree(np.column_stack([pos[free_plots, :2], rf * 1.0e9]))
        query = np.column_stack([xm, self.radar[cand_tracks] * 1.0e9])
        r_max = float(radius.max())
        k = min(self._knn, len(free_plots))
        while True:
            d, j = tree.query(query, k=k, distance_upper_bound=r_max)
            if k == 1:
                d, j = d[:, None], j[:, None]
            # a row whose k-th neighbour is still inside its radius may have more
            if k >= len(free_plots) or not np.any(d[:, -1] <= radius):
                break
            k = min(2 * k, len(free_plots))
            self._knn = max(self._knn, k)
        row, col = np.nonzero(d <= radius[:, None])
        return cand_tracks[row], free_plots[j[row, col]]
