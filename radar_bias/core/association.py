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
   square. For each candidate pair the track is predicted to the plot's own time and the
   EKF innovation gives d^2 = nu' S^-1 nu; where a plot falls outside that gate, the
   prediction with process noise x ``gate_q_scale`` is tried instead (a manoeuvre gate:
   the plot is then taken, and the update made, with the wider prediction, which is how a
   turn onset is caught before the adaptive q has reacted). Pairs with d^2 < gate_chi2 enter a global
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

from radar_bias.core.model import PlotTable, RadarSite
from radar_bias.core.tracking import (STATE_DIM, MultiRadarModel, adapt_q_scale, innovation,
                                      innovation_stats, predict, update)


class TrackIdSource:
    """Globally unique track ids across the radars of one chain."""

    def __init__(self):
        self.next_id = 0

    def take(self, n: int) -> np.ndarray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids


def assign_global_nearest(track_idx, plot_idx, cost):
    """Global nearest neighbour over a sparse gating graph.

    Inputs: candidate pairs (track_idx[k], plot_idx[k]) with cost[k]. Returns the indices k
    of the chosen pairs: a minimum-total-cost matching in which every track and every plot is
    used at most once. Solved per connected component of the bipartite graph with
    ``linear_sum_assignment`` (pairs outside the gate get a prohibitive cost and are
    dropped from the answer).
    """
    if len(cost) == 0:
        return np.zeros(0, np.int64)
    ut, ti = np.unique(track_idx, return_inverse=True)
    up, pi = np.unique(plot_idx, return_inverse=True)
    nt, npl = len(ut), len(up)
    if nt == len(cost) and npl == len(cost):      # no track or plot in two pairs: no conflict
        return np.arange(len(cost), dtype=np.int64)
    graph = coo_matrix((np.ones(len(cost)), (ti, nt + pi)), shape=(nt + npl, nt + npl))
    _, label = connected_components(graph, directed=False)
    comp = label[ti]
    # components with a single pair need no solver
    pairs_per_comp = np.bincount(comp, minlength=label.max() + 1)
    single = pairs_per_comp[comp] == 1
    chosen = [np.flatnonzero(single)]
    multi = np.flatnonzero(~single)
    if len(multi):
        order = multi[np.argsort(comp[multi], kind="stable")]
        bounds = np.flatnonzero(np.diff(comp[order])) + 1
        big = 1.0e9
        for group in np.split(order, bounds):   # loop over ambiguous clusters, not plots
            gt, lt = np.unique(ti[group], return_inverse=True)
            gp, lp = np.unique(pi[group], return_inverse=True)
            mat = np.full((len(gt), len(gp)), big)
            mat[lt, lp] = cost[group]
            rows, cols = linear_sum_assignment(mat)
            ok = mat[rows, cols] < big
            pos = {(a, b): k for a, b, k in zip(lt, lp, group)}
            chosen.append(np.array([pos[(a, b)] for a, b in zip(rows[ok], cols[ok])], np.int64))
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

    # ------------------------------------------------------------------ bookkeeping
    def pending_plots(self) -> int:
        return int(sum(len(p[0]) for p in self._pending))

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
        """Process pending chunks with index < end_chunk, in time order."""
        out = []
        if not self._pending:
            return out
        plots = PlotTable.concat([q[0] for q in self._pending])
        if len(plots) == 0:
            self._pending = []
            return out
        z = np.concatenate([q[1] for q in self._pending])
        r_cov = np.concatenate([q[2] for q in self._pending])
        pos = np.concatenate([q[3] for q in self._pending])
        chunk = np.floor(plots.time_s / self.chunk_s)
        done = chunk < end_chunk
        if done.any():
            idx = np.flatnonzero(done)
            idx = idx[np.lexsort((plots.time_s[idx], chunk[idx]))]
            c = chunk[idx]
            for grp in np.split(idx, np.flatnonzero(np.diff(c)) + 1):   # loop over chunks
                out.append(self._process_chunk(plots.select(grp), z[grp], r_cov[grp], pos[grp]))
                self._last_chunk = chunk[grp[0]]
        rest = np.flatnonzero(~done)
        self._pending = [(plots.select(rest), z[rest], r_cov[rest], pos[rest])] if len(rest) else []
        return out

    # ------------------------------------------------------------------ one chunk
    def _process_chunk(self, plots: PlotTable, z, r_cov, pos):
        cfg = self.config
        t = plots.time_s
        n = len(t)
        radar = plots.radar.astype(np.int64)
        counts = {}
        t0 = float(t[0])

        # 1. maintenance
        scan = self.model.scan_period[self.radar]
        stale = self.confirmed & (t0 - self.t_last > (cfg.max_missed_scans + 0.5) * scan)
        failed = ~self.confirmed & (t0 - self.t_start > (cfg.confirm_n - 0.5) * scan)
        if (stale | failed).any():
            self._keep_tracks(~(stale | failed))

        assigned = np.full(n, -1, np.int64)       # index into live tracks
        raw_addr = plots.target_address if cfg.use_address else np.zeros(n, np.uint32)
        has_addr = raw_addr != 0
        address = np.where(has_addr, (radar << 32) | raw_addr.astype(np.int64), 0)

        # 2. by address
        duplicate = np.zeros(n, bool)
        if has_addr.any():
            addr_plots = np.flatnonzero(has_addr)
            _, first = np.unique(address[addr_plots], return_index=True)
            dup = np.ones(len(addr_plots), bool)
            dup[first] = False
            duplicate[addr_plots[dup]] = True
            addr_plots = addr_plots[~dup]
            tracked = np.flatnonzero(self.address != 0)
            if len(tracked):
                order = np.argsort(self.address[tracked])
                sorted_addr = self.address[tracked][order]
                k = np.minimum(np.searchsorted(sorted_addr, address[addr_plots]), len(sorted_addr) - 1)
                hit = sorted_addr[k] == address[addr_plots]
                assigned[addr_plots[hit]] = tracked[order][k[hit]]
            counts["duplicate_address"] = int(duplicate.sum())

        # 3. kinematic, for plots without address
        free_plots = np.flatnonzero(~has_addr)
        used = np.zeros(len(self.track_id), bool)
        used[assigned[assigned >= 0]] = True
        cand_tracks = np.flatnonzero(~used & np.isin(self.radar, radar[free_plots]))
        pair = None
        if len(free_plots) and len(cand_tracks):
            t_mid = 0.5 * (t[0] + t[-1])
            dtm = t_mid - self.t_last[cand_tracks]
            xm = self.x[cand_tracks, :2] + dtm[:, None] * self.x[cand_tracks, 3:5]
            pv = self.p[cand_tracks]
            var_pos = (pv[:, 0, 0] + pv[:, 1, 1] + dtm ** 2 * (pv[:, 3, 3] + pv[:, 4, 4])
                       + np.maximum(self.q_scale[cand_tracks], cfg.gate_q_scale) * cfg.q_horizontal * np.abs(dtm) ** 3)
            rng = plots.range_m[free_plots]
            meas_var = np.max(self.model.range_var[radar[free_plots]]
                              + rng ** 2 * self.model.azimuth_var[radar[free_plots]])
            radius = (np.sqrt(cfg.gate_chi2 * (var_pos + meas_var))
                      + cfg.max_speed_mps * (t[-1] - t[0]) + 1.0)
            tree = cKDTree(np.column_stack([pos[free_plots, :2], radar[free_plots] * 1.0e9]))
            lists = tree.query_ball_point(np.column_stack([xm, self.radar[cand_tracks] * 1.0e9]), r=radius)
            lens = np.fromiter((len(l) for l in lists), np.int64, len(lists))
            if lens.sum():
                ti = np.repeat(cand_tracks, lens)
                pj = free_plots[np.concatenate([np.asarray(l, np.int64) for l in lists if l])]
                dt = t[pj] - self.t_last[ti]
                xp, pp = predict(self.x[ti], self.p[ti], dt, self.params, self.q_scale[ti])
                zp, h = self.model.predict_measurement(xp[:, :3], radar[pj])
                nu = innovation(z[pj], zp)
                _, _, d2, logdet = innovation_stats(pp, h, r_cov[pj], nu)
                # manoeuvre gate: a plot outside the normal gate but inside the gate of the
                # prediction with q x gate_q_scale is taken with that wider prediction
                _, pw = predict(self.x[ti], self.p[ti], dt, self.params,
                                np.maximum(self.q_scale[ti], cfg.gate_q_scale))
                _, _, d2w, logdetw = innovation_stats(pw, h, r_cov[pj], nu)
                wide = d2 >= cfg.gate_chi2
                pp = np.where(wide[:, None, None], pw, pp)
                d2, logdet = np.where(wide, d2w, d2), np.where(wide, logdetw, logdet)
                ok = d2 < cfg.gate_chi2
                ti, pj = ti[ok], pj[ok]
                k = assign_global_nearest(ti, pj, (d2 + logdet)[ok])
                sel = np.flatnonzero(ok)[k]
                pair = [ti[k], pj[k], xp[sel], pp[sel], nu[sel], h[sel]]
                assigned[pj[k]] = ti[k]

        # 4. batched EKF update: address pairs (predicted here) + kinematic pairs
        filtered = pos.copy()
        by_addr = np.flatnonzero((assigned >= 0) & has_addr)
        if len(by_addr):
            ti = assigned[by_addr]
            xp, pp = predict(self.x[ti], self.p[ti], t[by_addr] - self.t_last[ti], self.params, self.q_scale[ti])
            zp, h = self.model.predict_measurement(xp[:, :3], radar[by_addr])
            new = [ti, by_addr, xp, pp, innovation(z[by_addr], zp), h]
            pair = new if pair is None else [np.concatenate([a, b]) for a, b in zip(pair, new)]
        if pair is not None and len(pair[0]):
            ct, cp, xp, pp, nu, h = pair
            xu, pu, nis = update(xp, pp, nu, h, r_cov[cp])
            self.x[ct], self.p[ct] = xu, pu
            self.t_last[ct] = t[cp]
            self.hits[ct] += 1
            self.nis_avg[ct], self.q_scale[ct] = adapt_q_scale(self.nis_avg[ct], nis, self.params)
            filtered[cp] = xu[:, :3]

        track_of_plot = np.full(n, -1, np.int64)
        ok = assigned >= 0
        track_of_plot[ok] = self.track_id[assigned[ok]]

        # 5. new tentative tracks from the remaining plots
        new = np.flatnonzero(~ok & ~duplicate)
        if len(new):
            x0, p0 = self.model.initial_state(pos[new], radar[new], r_cov[new])
            track_of_plot[new] = self._append_tracks(x0, p0, t[new], radar[new], address[new])

        # 6. confirmation with the speed test (clutter rejection)
        tent = np.flatnonzero(~self.confirmed & (self.hits >= cfg.confirm_m))
        if len(tent):
            speed = np.hypot(self.x[tent, 3], self.x[tent, 4])
            self.confirmed[tent] = (speed >= cfg.min_speed_mps) & (speed <= cfg.max_speed_mps)
        return plots, track_of_plot, filtered, counts
