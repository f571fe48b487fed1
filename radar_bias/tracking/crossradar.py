"""Cross-radar association: confirmed tracks of different radars -> aircraft.

Works before the biases are known. Two tracks of different radars are candidates for
the same aircraft when

* both carry a Mode S address: iff the addresses are equal (no kinematics needed);
* otherwise, on a common time grid (step ``pair_sample_s``) over their overlap, their
  filtered positions agree within a bias-tolerant gate on at least ``pair_min_fraction``
  of the samples.

The comparison is made in the polar coordinates of a reference radar, the one whose
track has no reported altitude if there is one (its height is unknown, so only its
slant range and azimuth are data), else the first track's radar. Both positions are
expressed there as (r, az) and

    d = sqrt((r_a - r_b)^2 + (r_ref (az_a - az_b))^2)

must satisfy d <= G with the gate the sum over both radars k of the worst-case bias
displacement plus noise:

    G = sum_k [dr_max + g_max r_k + da_max r_k + dt_max v] + 4 sqrt(sum_k sigma_k^2)
    sigma_k^2 = sigma_r,k^2 + (r_k sigma_az,k)^2

(triangle inequality: each radar's bias moves its track by at most its term). Where both
tracks report altitude, |h_a - h_b| <= max_altitude_difference_m is also required (altitude
carries no radar bias). Where neither does, the gate is widened by the effect of the
unknown height on ground range.

Candidate pairs come from a KD-tree over (e, n, grid index x 1e9) of the samples, so only
samples at the same grid time and within the largest gate are compared, and only where at
least one of the two tracks has no address (``_candidate_pairs``). The score of a
pair is cost = mean (d / G)^2 over in-gate samples + (1 - in-gate fraction). Tracks are
merged greedily in order of increasing cost (union-find); a merge is refused when it
would put two tracks of one radar that overlap in time (by more than the deletion delay,
(max_missed_scans + 1) scans) into one aircraft, and when it would give one aircraft two
different Mode S addresses.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from radar_bias.model.geodesy import enu_to_polar, wrap_angle
from radar_bias.model import work


def _track_summary(data, track_ids, inv):
    """Per track: radar, first/last time, address (most frequent non-zero), altitude flag."""
    n = len(track_ids)
    p = data.plots
    radar = np.zeros(n, np.int64)
    radar[inv] = p.radar
    t_first = np.full(n, np.inf)
    t_last = np.full(n, -np.inf)
    np.minimum.at(t_first, inv, p.time_s)
    np.maximum.at(t_last, inv, p.time_s)
    alt_frac = np.bincount(inv, weights=np.isfinite(p.altitude_m), minlength=n) / np.bincount(inv, minlength=n)
    address = np.zeros(n, np.uint32)
    has = p.target_address != 0
    if has.any():
        # (track, address) pairs as one int64 key (24-bit addresses): a 1-D unique
        keys, cnt = np.unique((inv[has].astype(np.int64) << 32) | p.target_address[has].astype(np.int64),
                              return_counts=True)
        pairs = np.stack([keys >> 32, keys & 0xFFFFFFFF])
        order = np.lexsort((cnt, pairs[0]))          # last of each track = most frequent
        last = np.r_[np.flatnonzero(np.diff(pairs[0][order])), len(order) - 1]
        address[pairs[0][order][last]] = pairs[1][order][last]
    return radar, t_first, t_last, address, alt_frac >= 0.5


def _samples(data, inv, n_tracks, step):
    """Filtered positions and reported altitude of every track interpolated on the grid
    k * step inside its own time span (no extrapolation). Loop over tracks."""
    p = data.plots
    order = np.lexsort((p.time_s, inv))
    bounds = np.flatnonzero(np.diff(inv[order])) + 1
    pieces = [idx for idx in np.split(order, bounds) if len(idx)]
    # grid points per track first, so that the outputs are filled in place (not a list of
    # per-track pieces and their concatenation at once)
    k_first = np.array([np.ceil(p.time_s[idx[0]] / step) for idx in pieces])
    k_last = np.array([np.floor(p.time_s[idx[-1]] / step) for idx in pieces])
    count = np.maximum(k_last - k_first + 1, 0).astype(np.int64) if pieces else np.zeros(0, np.int64)
    total = int(count.sum())
    s_track = np.empty(total, np.int64)
    s_k = np.empty(total, np.int64)
    s_pos = np.empty((total, 3))
    s_alt = np.empty(total)
    s_speed = np.empty(total)
    at = 0
    for idx, k0, k1, m in zip(pieces, k_first, k_last, count):
        if m == 0:
            continue
        tr = inv[idx[0]]
        t = p.time_s[idx]
        k = np.arange(k0, k1 + 1)
        tg = k * step
        enu = data.filtered_enu[idx]
        out = slice(at, at + m)
        for c in range(3):
            s_pos[out, c] = np.interp(tg, t, enu[:, c])
        alt = p.altitude_m[idx]
        fin = np.isfinite(alt)
        s_alt[out] = np.interp(tg, t[fin], alt[fin]) if fin.sum() >= 1 else np.nan
        dur = max(t[-1] - t[0], 1e-9)
        s_speed[out] = np.hypot(*(enu[-1, :2] - enu[0, :2])) / dur if len(t) > 1 else 0.0
        s_track[out] = tr
        s_k[out] = k.astype(np.int64)
        at += m
    return s_track, s_k, s_pos, s_alt, s_speed


def associate_tracks(data, config) -> np.ndarray:
    """Aircraft id per plot of ``data`` (-1 where track_id is -1). See module docstring."""
    from radar_bias.tracking.ekf import RadarMeasurementModel

    aircraft = np.full(len(data.plots), -1, np.int64)
    conf = np.flatnonzero(data.track_id >= 0)
    if len(conf) == 0:
        return aircraft
    # every row confirmed (the streaming chain's maps pass only those): no copy
    sub = data if len(conf) == len(data.plots) else data.confirmed()
    track_ids, inv = np.unique(sub.track_id, return_inverse=True)
    n = len(track_ids)
    radar, t_first, t_last, address, has_alt = _track_summary(sub, track_ids, inv)
    step = config.pair_sample_s
    s_track, s_k, s_pos, s_alt, s_speed = _samples(sub, inv, n, step)
    params = config.filter_params()
    models = [RadarMeasurementModel(s, data.frame, params) for s in data.sites]
    site_enu = np.array([data.frame.ecef_to_enu(m.geometry.origin_ecef) for m in models])
    rsig = np.array([s.range_sigma_m for s in data.sites])
    asig = np.array([s.azimuth_sigma_rad for s in data.sites])

    cost_of = {}
    if len(s_track) > 1:
        # farthest sample from any site (one pass per site: no samples x sites temporary)
        max_r = max(float(np.max(np.hypot(s_pos[:, 0] - se[0], s_pos[:, 1] - se[1]))) for se in site_enu) \
            if len(s_pos) else 0.0
        v_max = config.max_speed_mps
        per_radar_max = (config.max_range_offset_m + (config.max_range_gain + config.max_azimuth_offset_rad) * max_r
                         + config.max_time_offset_s * v_max + 4.0 * np.sqrt(np.max(rsig ** 2 + (max_r * asig) ** 2)))
        # unknown height of tracks without altitude shifts their ground position
        pregate = 2.0 * per_radar_max + 0.5 * config.assumed_altitude_sigma_m
        a, b = _candidate_pairs(s_pos, s_k, s_track, radar, address, pregate)
        if len(a):
            # in blocks of pairs, so that the per-pair temporaries (positions in each
            # reference radar's frame, gates) stay small however many pairs there are.
            # Pass 1: the distinct track pairs (one int64 key min * n + max a pair).
            # Pass 2: per block, its pairs' in-gate count and sum of (d / G)^2 added into
            # the per-track-pair totals by np.add.at, which adds in pair order exactly as
            # one bincount over all pairs would (the same sums, bit for bit), without the
            # key, inverse index and weights of every pair at once
            block = 200_000

            def pair_key(lo, hi):
                ta, tb = s_track[a[lo:hi]], s_track[b[lo:hi]]
                return np.minimum(ta, tb) * n + np.maximum(ta, tb)

            uk = np.unique(np.concatenate([np.unique(pair_key(i, i + block)) for i in range(0, len(a), block)]))
            n_in = np.zeros(len(uk))
            c_sum = np.zeros(len(uk))
            for i in range(0, len(a), block):
                work.tick()
                ai, bi = a[i:i + block], b[i:i + block]
                d, gate, alt_ok = _discrepancy(ai, bi, s_track, s_pos, s_alt, s_speed,
                                               radar, has_alt, models, site_enu, rsig, asig, config)
                in_gate = (d <= gate) & alt_ok
                ki = np.searchsorted(uk, pair_key(i, i + block))
                np.add.at(n_in, ki, in_gate.astype(float))
                np.add.at(c_sum, ki, np.where(in_gate, (d / gate) ** 2, 0.0))
                del d, gate, alt_ok, in_gate, ki
            del a, b
            lo_u, hi_u = uk // n, uk % n
            k0 = np.ceil(np.maximum(t_first[lo_u], t_first[hi_u]) / step)
            k1 = np.floor(np.minimum(t_last[lo_u], t_last[hi_u]) / step)
            n_overlap = np.maximum(k1 - k0 + 1, 1)
            frac = n_in / n_overlap
            ok = (n_in >= np.minimum(config.pair_min_samples, n_overlap)) & (frac >= config.pair_min_fraction)
            both_addr = (address[lo_u] != 0) & (address[hi_u] != 0)
            ok &= ~both_addr                      # decided by address below
            cost = c_sum / np.maximum(n_in, 1) + (1.0 - frac)
            for l, h, c in zip(lo_u[ok], hi_u[ok], cost[ok]):
                cost_of[(int(l), int(h))] = float(c)
    # address pairs: same address on different radars -> same aircraft
    with_addr = np.flatnonzero(address != 0)
    if len(with_addr):
        order = with_addr[np.argsort(address[with_addr], kind="stable")]
        bounds = np.flatnonzero(np.diff(address[order])) + 1
        for grp in np.split(order, bounds):
            work.tick()
            for ii, i in enumerate(grp):
                for j in grp[ii + 1:]:
                    if radar[i] != radar[j]:
                        cost_of[(int(min(i, j)), int(max(i, j)))] = -1.0
    # a broken track and its successor may overlap while the old one awaits deletion
    tol = np.array([site.scan_period_s for site in data.sites])[radar] * (config.max_missed_scans + 1.0)
    label = _greedy_merge(cost_of, radar, t_first, t_last, n, tol, address)
    _, ac = np.unique(label, return_inverse=True)
    aircraft[conf] = ac[inv]
    return aircraft


def _candidate_pairs(s_pos, s_k, s_track, radar, address, pregate, chunk=50_000):
    """Sample pairs (a, b) at the same grid time, within ``pregate`` horizontally, of tracks
    of different radars, at least one of them without a Mode S address (pairs of tracks
    that both carry one are decided by the address alone, so their kinematics are never
    compared: on a network of secondary radars that is most of the pairs). One KD-tree over
    (e, n, grid index x 1e9) of all samples, queried with the samples of tracks without
    address; a pair of two such samples is kept once (a < b)."""
    pts = np.column_stack([s_pos[:, :2], s_k * 1.0e9])
    no_addr = np.flatnonzero(address[s_track] == 0)
    if len(no_addr) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tree = cKDTree(pts)
    s_radar = radar[s_track]
    s_no_addr = address[s_track] == 0
    n_s = np.int64(len(pts))
    keys = []
    # queried in chunks, so that the raw neighbour lists (same-radar and duplicate pairs
    # included) never exist for all samples at once; each kept pair as one int64 key
    # lo * n_samples + hi (lo < hi): 8 bytes a pair, sorted in place, instead of the two
    # index arrays, their lexsort order and the sorted copies at once
    for start in range(0, len(no_addr), chunk):
        work.tick()
        q = no_addr[start:start + chunk]
        found = cKDTree(pts[q]).sparse_distance_matrix(tree, pregate, output_type="ndarray")
        a = q[found["i"]].astype(np.int64)
        b = found["j"].astype(np.int64)
        del found
        keep = (s_radar[a] != s_radar[b]) & (~s_no_addr[b] | (a < b))
        a, b = a[keep], b[keep]
        keys.append(np.minimum(a, b) * n_s + np.maximum(a, b))   # the order of query_pairs (a < b)
        del a, b, keep
    del tree, pts
    key = np.concatenate(keys)
    del keys
    key.sort()                                        # = lexsort((hi, lo)): lo major, hi minor
    return key // n_s, key % n_s


def _discrepancy(a, b, s_track, s_pos, s_alt, s_speed, radar, has_alt, models, site_enu, rsig, asig, config):
    """d, G and the altitude test for sample pairs (a, b); see the module docstring."""
    ta, tb = s_track[a], s_track[b]
    ra, rb = radar[ta], radar[tb]
    # reference radar: the one without altitude if exactly one lacks it, else a's
    swap = has_alt[ta] & ~has_alt[tb]
    ref = np.where(swap, rb, ra)
    d = np.zeros(len(a))
    for k, m in enumerate(models):
        sel = np.flatnonzero(ref == k)
        if len(sel) == 0:
            continue
        r1, az1, _ = enu_to_polar(m.to_site(s_pos[a[sel]]))
        r2, az2, _ = enu_to_polar(m.to_site(s_pos[b[sel]]))
        d[sel] = np.hypot(r1 - r2, 0.5 * (r1 + r2) * wrap_angle(az1 - az2))
    mid = 0.5 * (s_pos[a] + s_pos[b])
    rng_a = np.linalg.norm(mid - site_enu[ra], axis=-1)
    rng_b = np.linalg.norm(mid - site_enu[rb], axis=-1)
    speed = np.maximum(s_speed[a], s_speed[b])
    per = lambda rng: (config.max_range_offset_m + (config.max_range_gain + config.max_azimuth_offset_rad) * rng
                       + config.max_time_offset_s * speed)
    noise = np.sqrt(rsig[ra] ** 2 + (rng_a * asig[ra]) ** 2 + rsig[rb] ** 2 + (rng_b * asig[rb]) ** 2)
    gate = per(rng_a) + per(rng_b) + 4.0 * noise
    neither = ~has_alt[ta] & ~has_alt[tb]
    # both heights unknown: ground range error ~ (h / ground range) * height error
    gate = gate + np.where(neither, config.assumed_altitude_sigma_m * np.clip(
        config.assumed_altitude_m / np.maximum(rng_a, 1.0), 0.0, 1.0), 0.0)
    both = has_alt[ta] & has_alt[tb]
    dh = np.abs(s_alt[a] - s_alt[b])
    alt_ok = ~both | ~np.isfinite(dh) | (dh <= config.max_altitude_difference_m)
    return d, gate, alt_ok


def _greedy_merge(cost_of, radar, t_first, t_last, n, overlap_tol, address=None):
    """Union-find merge of track pairs in increasing cost, refusing merges that would put
    two tracks of one radar overlapping in time by more than ``overlap_tol`` (per track)
    into one aircraft, or two different Mode S addresses (``address`` per track, 0 = none):
    an aircraft has one address, so a track without one that matches two addressed
    aircraft in turn (a primary track that swapped targets) joins only the better match,
    instead of fusing both aircraft into one."""
    parent = np.arange(n)
    members = {i: [i] for i in range(n)}
    group_address = np.zeros(n, np.int64) if address is None else np.asarray(address, np.int64).copy()

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (i, j), _ in sorted(cost_of.items(), key=lambda kv: kv[1]):
        work.tick()
        ri, rj = find(i), find(j)
        if ri == rj:
            continue
        mi, mj = np.array(members[ri]), np.array(members[rj])
        same = radar[mi][:, None] == radar[mj][None, :]
        overlap = (np.minimum(t_last[mi][:, None], t_last[mj][None, :])
                   - np.maximum(t_first[mi][:, None], t_first[mj][None, :])
                   > np.minimum(overlap_tol[mi][:, None], overlap_tol[mj][None, :]))
        if np.any(same & overlap):
            continue
        ai, aj = group_address[ri], group_address[rj]
        if ai and aj and ai != aj:
            continue
        group_address[ri] = ai or aj
        parent[rj] = ri
        members[ri].extend(members.pop(rj))
    return np.array([find(i) for i in range(n)])
