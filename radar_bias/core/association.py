"""Per-radar plot -> track association.

One ``RadarTracker`` per radar. Plots are processed in time chunks of
``scan_period / chunks_per_scan`` seconds (so each aircraft gives at most one plot per
chunk); in each chunk:

1. Track maintenance. A confirmed track is deleted when it has had no plot for
   ``max_missed_scans + 0.5`` scans; a tentative track is deleted when N scans have passed
   since its first plot without M hits (M-of-N confirmation).
2. Address association. A plot with a Mode S address goes to the live track carrying that
   address (sorted-array lookup, vectorised), or starts a new one.
3. Kinematic association of the other plots (no address): every live track not yet updated
   in this chunk is predicted to the chunk's mid time; a KD-tree over the plots' horizontal
   positions (``scipy.spatial.cKDTree.query_ball_point``) finds candidate plots within a
   radius covering the gate, so the work grows with the number of tracks, not with its
   square. For each candidate pair the track is predicted to the plot's own time and the
   EKF innovation gives d^2 = nu' S^-1 nu; pairs with d^2 < gate_chi2 enter a global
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

Track ids are global integers from a shared ``TrackIdSource``; plots keep the id of the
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
from radar_bias.core.tracking import (STATE_DIM, RadarMeasurementModel, adapt_q_scale, innovation,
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


class RadarTracker:
    """Tracks of one radar; see the module docstring for the algorithm."""

    def __init__(self, radar_index: int, site: RadarSite, frame, config, ids: TrackIdSource):
        self.radar_index = radar_index
        self.site = site
        self.config = config
        self.params = config.filter_params()
        self.model = RadarMeasurementModel(site, frame, self.params)
        self.ids = ids
        self.chunk_s = site.scan_period_s / config.chunks_per_scan
        self._pending = PlotTable.empty()
        self._pending_chunk = None
        self._last_chunk = -np.inf
        n = 0
        self.track_id = np.zeros(n, np.int64)
        self.x = np.zeros((n, STATE_DIM))
        self.p = np.zeros((n, STATE_DIM, STATE_DIM))
        self.t_last = np.zeros(n)
        self.t_start = np.zeros(n)
        self.hits = np.zeros(n, np.int64)
        self.confirmed = np.zeros(n, bool)
        self.address = np.zeros(n, np.uint32)
        self.nis_avg = np.zeros(n)
        self.q_scale = np.ones(n)
        # confirmed tracks already deleted: (id, last time), kept while inside the window
        self._retired_ids = np.zeros(0, np.int64)
        self._retired_last = np.zeros(0)

    # ------------------------------------------------------------------ bookkeeping
    def pending_plots(self) -> int:
        return len(self._pending)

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
        for name in ("track_id", "x", "p", "t_last", "t_start", "hits", "confirmed", "address",
                     "nis_avg", "q_scale"):
            setattr(self, name, getattr(self, name)[keep])

    def _append_tracks(self, x, p, t, address):
        n = len(t)
        new_ids = self.ids.take(n)
        self.track_id = np.concatenate([self.track_id, new_ids])
        self.x = np.concatenate([self.x, x])
        self.p = np.concatenate([self.p, p])
        self.t_last = np.concatenate([self.t_last, t])
        self.t_start = np.concatenate([self.t_start, t])
        self.hits = np.concatenate([self.hits, np.ones(n, np.int64)])
        self.confirmed = np.concatenate([self.confirmed, np.zeros(n, bool)])
        self.address = np.concatenate([self.address, address.astype(np.uint32)])
        self.nis_avg = np.concatenate([self.nis_avg, np.ones(n)])
        self.q_scale = np.concatenate([self.q_scale, np.ones(n)])
        return new_ids

    # ------------------------------------------------------------------ input
    def add(self, plots: PlotTable):
        """Queue plots (time ordered) and process every chunk they complete.

        Returns a list of (plots, track_id, filtered_enu, rejected counts) per processed chunk.
        """
        out = []
        chunk = np.floor(plots.time_s / self.chunk_s)
        late = chunk <= self._last_chunk
        if late.any():
            out.append((PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3)),
                        {"out_of_order": int(late.sum())}))
            plots, chunk = plots.select(~late), chunk[~late]
        if len(plots) == 0:
            return out
        allp = PlotTable.concat([self._pending, plots])
        allc = np.floor(allp.time_s / self.chunk_s)
        newest = allc.max()
        done = allc < newest
        if done.any():
            ready = allp.select(done)
            rc = allc[done]
            order = np.argsort(rc, kind="stable")
            ready, rc = ready.select(order), rc[order]
            bounds = np.flatnonzero(np.diff(rc)) + 1
            for idx in np.split(np.arange(len(rc)), bounds):
                out.append(self._process_chunk(ready.select(idx)))
                self._last_chunk = rc[idx[0]]
        self._pending = allp.select(~done)
        return out

    def flush(self):
        if len(self._pending) == 0:
            return []
        out = [self._process_chunk(self._pending)]
        self._last_chunk = np.floor(self._pending.time_s.max() / self.chunk_s)
        self._pending = PlotTable.empty()
        return out

    # ------------------------------------------------------------------ one chunk
    def _process_chunk(self, plots: PlotTable):
        cfg = self.config
        scan = self.site.scan_period_s
        plots = plots.sorted_by_time()
        t = plots.time_s
        counts = {}
        z, r_cov = self.model.measurement(plots.range_m, plots.azimuth_rad, plots.altitude_m)
        pos = self.model.plot_positions(z)
        reachable = np.all(np.isfinite(pos), axis=1)
        counts["unreachable_altitude"] = int(np.count_nonzero(~reachable))
        if not reachable.all():
            plots, z, r_cov, pos, t = plots.select(reachable), z[reachable], r_cov[reachable], pos[reachable], t[reachable]
        n = len(t)
        if n == 0:
            return plots, np.zeros(0, np.int64), np.zeros((0, 3)), counts
        t0 = float(t[0])

        # 1. maintenance
        age = t0 - self.t_start
        stale = self.confirmed & (t0 - self.t_last > (cfg.max_missed_scans + 0.5) * scan)
        failed = ~self.confirmed & (age > (cfg.confirm_n - 0.5) * scan)
        if (stale | failed).any():
            self._keep_tracks(~(stale | failed))

        assigned = np.full(n, -1, np.int64)       # index into live tracks
        address = plots.target_address if cfg.use_address else np.zeros(n, np.uint32)
        has_addr = address != 0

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
                k = np.searchsorted(sorted_addr, address[addr_plots])
                k = np.minimum(k, len(sorted_addr) - 1)
                hit = sorted_addr[k] == address[addr_plots]
                assigned[addr_plots[hit]] = tracked[order][k[hit]]
        counts["duplicate_address"] = int(duplicate.sum())

        # 3. kinematic, for plots without address
        free_plots = np.flatnonzero(~has_addr)
        used = np.zeros(len(self.track_id), bool)
        used[assigned[assigned >= 0]] = True
        cand_tracks = np.flatnonzero(~used)
        pair_x = pair_p = pair_nu = pair_h = None
        chosen_t = chosen_p = np.zeros(0, np.int64)
        if len(free_plots) and len(cand_tracks):
            t_mid = 0.5 * (t[0] + t[-1])
            dtm = t_mid - self.t_last[cand_tracks]
            xm = self.x[cand_tracks, :2] + dtm[:, None] * self.x[cand_tracks, 3:5]
            pv = self.p[cand_tracks]
            var_pos = (pv[:, 0, 0] + pv[:, 1, 1] + dtm ** 2 * (pv[:, 3, 3] + pv[:, 4, 4])
                       + self.q_scale[cand_tracks] * cfg.q_horizontal * np.abs(dtm) ** 3)
            rng = plots.range_m[free_plots]
            meas_var = np.max(self.site.range_sigma_m ** 2 + (rng * self.site.azimuth_sigma_rad) ** 2)
            radius = (np.sqrt(cfg.gate_chi2 * (var_pos + meas_var))
                      + cfg.max_speed_mps * (t[-1] - t[0]) + 1.0)
            tree = cKDTree(pos[free_plots, :2])
            lists = tree.query_ball_point(xm, r=radius)
            lens = np.fromiter((len(l) for l in lists), np.int64, len(lists))
            if lens.sum():
                ti = np.repeat(cand_tracks, lens)
                pj = free_plots[np.concatenate([np.asarray(l, np.int64) for l in lists if l])]
                dt = t[pj] - self.t_last[ti]
                xp, pp = predict(self.x[ti], self.p[ti], dt, self.params, self.q_scale[ti])
                zp, h = self.model.predict_measurement(xp[:, :3])
                nu = innovation(z[pj], zp)
                _, _, d2, logdet = innovation_stats(pp, h, r_cov[pj], nu)
                ok = d2 < cfg.gate_chi2
                ti, pj, xp, pp, h, nu, d2, logdet = (a[ok] for a in (ti, pj, xp, pp, h, nu, d2, logdet))
                k = assign_global_nearest(ti, pj, d2 + logdet)
                chosen_t, chosen_p = ti[k], pj[k]
                pair_x, pair_p, pair_nu, pair_h = xp[k], pp[k], nu[k], h[k]
                assigned[chosen_p] = chosen_t

        # 4. batched EKF update: address pairs (predicted here) + kinematic pairs
        filtered = pos.copy()
        by_addr = np.flatnonzero((assigned >= 0) & has_addr)
        if len(by_addr):
            ti = assigned[by_addr]
            xp, pp = predict(self.x[ti], self.p[ti], t[by_addr] - self.t_last[ti], self.params, self.q_scale[ti])
            zp, h = self.model.predict_measurement(xp[:, :3])
            nu = innovation(z[by_addr], zp)
            if pair_x is None:
                pair_x, pair_p, pair_nu, pair_h = xp, pp, nu, h
                chosen_t, chosen_p = ti, by_addr
            else:
                pair_x, pair_p = np.concatenate([pair_x, xp]), np.concatenate([pair_p, pp])
                pair_nu, pair_h = np.concatenate([pair_nu, nu]), np.concatenate([pair_h, h])
                chosen_t, chosen_p = np.concatenate([chosen_t, ti]), np.concatenate([chosen_p, by_addr])
        if len(chosen_t):
            xu, pu, nis = update(pair_x, pair_p, pair_nu, pair_h, r_cov[chosen_p])
            self.x[chosen_t], self.p[chosen_t] = xu, pu
            self.t_last[chosen_t] = t[chosen_p]
            self.hits[chosen_t] += 1
            self.nis_avg[chosen_t], self.q_scale[chosen_t] = adapt_q_scale(self.nis_avg[chosen_t], nis, self.params)
            filtered[chosen_p] = xu[:, :3]

        track_of_plot = np.full(n, -1, np.int64)
        ok = assigned >= 0
        track_of_plot[ok] = self.track_id[assigned[ok]]

        # 5. new tentative tracks from the remaining plots
        new = np.flatnonzero(~ok & ~duplicate)
        if len(new):
            x0, p0 = self.model.initial_state(z[new], r_cov[new])
            track_of_plot[new] = self._append_tracks(x0, p0, t[new], address[new])

        # 6. confirmation with the speed test (clutter rejection)
        speed = np.hypot(self.x[:, 3], self.x[:, 4])
        confirm = (~self.confirmed & (self.hits >= cfg.confirm_m)
                   & (speed >= cfg.min_speed_mps) & (speed <= cfg.max_speed_mps))
        self.confirmed |= confirm
        return plots, track_of_plot, filtered, counts
