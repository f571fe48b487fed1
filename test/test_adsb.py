"""ADS-B loader: cleaning on a synthetic file with known defects, and the real file."""
import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from radar_bias.sim import adsb
from radar_bias.model.geodesy import ecef_to_geodetic

REAL = Path(__file__).resolve().parents[1] / "data" / "adsb" / "paris-2021-10-07.json.gz"
T0_MS = 1_633_608_000_000


def _track(icao, n, lat0, lon0, dlat, alt_ft, t_start_s=0):
    return [{"timestamp": T0_MS + 1000 * (t_start_s + k), "icao24": icao, "callsign": "TST1 ",
             "latitude": lat0 + dlat * k, "longitude": lon0 + 0.5 * dlat * k, "altitude": alt_ft + 10.0 * k,
             "groundspeed": 400.0, "track": 20.0, "vertical_rate": 600.0, "squawk": "1000",
             "onground": False} for k in range(n)]


@pytest.fixture()
def defects(tmp_path):
    """Two aircraft, one straight 600 s flight with: 30 stale repeats, 2 altitude outliers,
    a 60 s gap, 5 on-ground and 5 null-altitude reports; returns (path, expectations)."""
    a = _track("3c6444", 600, 48.0, 2.0, 0.002, 20000.0)
    stale = list(range(100, 400, 10))
    for k in stale:                      # position not refreshed: previous position again
        a[k]["latitude"], a[k]["longitude"] = a[k - 1]["latitude"], a[k - 1]["longitude"]
    a[255]["altitude"] = 123100.0        # the README's kind of outlier
    a[263]["altitude"] += 5000.0         # a jump inside the plausible band
    gap = range(450, 510)                # 60 s without reports
    a = [r for k, r in enumerate(a) if k not in gap]
    ground = _track("3c6444", 5, 47.9, 2.0, 0.0001, 0.0, t_start_s=-100)
    for r in ground:
        r["onground"] = True
    nulls = _track("3c6444", 5, 47.9, 2.0, 0.0001, 0.0, t_start_s=-50)
    for r in nulls:
        r["altitude"] = None
    b = _track("4ca1fa", 200, 49.0, 3.0, -0.002, 30000.0)
    records = a + ground + nulls + b
    np.random.default_rng(0).shuffle(records)   # the loader must not rely on file order
    path = tmp_path / "adsb.json.gz"
    with gzip.open(path, "wt") as fh:
        json.dump(records, fh)
    return path, {"stale": len(stale), "outliers": 2, "onground": 5, "missing": 5,
                  "gap_start_s": 449.0, "gap_end_s": 510.0}


def test_cleaning_removes_defects(defects):
    path, want = defects
    report = {}
    traffic = adsb.load_adsb(path, max_gap_s=20.0, min_segment_s=30.0, report=report)
    assert report["stale"] == want["stale"]
    assert report["onground"] == want["onground"]
    assert report["missing"] == want["missing"]
    assert report["altitude_outlier"] + report["altitude_bounds"] == want["outliers"]
    assert traffic.n_aircraft == 2
    assert sorted(traffic.address.tolist()) == [0x3C6444, 0x4CA1FA]
    # no stale positions left, no outlier altitude, altitudes converted ft -> m
    same = traffic.segment[1:] == traffic.segment[:-1]
    assert np.all(np.any(np.diff(traffic.ecef, axis=0)[same] != 0, axis=1))
    _, _, h = ecef_to_geodetic(traffic.ecef)
    assert np.allclose(h, traffic.height_m, atol=1e-3)
    a = traffic.aircraft == int(np.flatnonzero(traffic.address == 0x3C6444)[0])
    t_rel = traffic.time_s[a] - T0_MS / 1000
    expected_ft = 20000.0 + 10.0 * t_rel
    assert np.allclose(traffic.height_m[a], expected_ft * adsb.FEET)
    # the gap splits the flight into two segments
    assert len(np.unique(traffic.segment[a])) == 2


def test_gaps_are_not_bridged(defects):
    path, want = defects
    traffic = adsb.resample(adsb.load_adsb(path, max_gap_s=20.0, min_segment_s=30.0), 1.0)
    ac = int(np.flatnonzero(traffic.address == 0x3C6444)[0])
    t_rel = traffic.time_s[traffic.aircraft == ac] - T0_MS / 1000
    assert not np.any((t_rel > want["gap_start_s"]) & (t_rel < want["gap_end_s"]))
    assert np.allclose(np.diff(t_rel)[np.diff(t_rel) < 30], 1.0)
    probe = T0_MS / 1000 + np.array([want["gap_start_s"] - 1, 480.0, want["gap_end_s"] + 1])
    pos = adsb.interpolate(traffic, ac, probe)
    assert np.all(np.isfinite(pos[[0, 2]])) and np.all(np.isnan(pos[1]))
    # a larger max_gap_s bridges it, by choice
    bridged = adsb.load_adsb(path, max_gap_s=120.0, min_segment_s=30.0)
    ac2 = int(np.flatnonzero(bridged.address == 0x3C6444)[0])
    assert len(np.unique(bridged.segment[bridged.aircraft == ac2])) == 1


def test_other_encodings(tmp_path):
    """Plain JSON with ISO time stamps and JSON lines are read the same way."""
    recs = _track("abc123", 120, 48.0, 2.0, 0.002, 10000.0)
    iso = [dict(r, timestamp=np.datetime_as_string(np.datetime64(r["timestamp"], "ms")) + "Z") for r in recs]
    p1 = tmp_path / "a.json"
    p1.write_text(json.dumps(iso))
    p2 = tmp_path / "b.jsonl"
    p2.write_text("\n".join(json.dumps(r) for r in recs))
    t1 = adsb.load_adsb(p1, min_segment_s=30.0)
    t2 = adsb.load_adsb(p2, min_segment_s=30.0)
    assert np.allclose(t1.time_s, t2.time_s) and np.allclose(t1.ecef, t2.ecef)
    assert len(t1) == 120


def test_real_file():
    report = {}
    traffic = adsb.load_adsb(REAL, max_gap_s=20.0, report=report)
    raw = adsb.read_adsb_json(REAL)
    assert report["records_in"] == len(raw)
    # every airborne exact position repeat of the raw file is gone
    air = ~raw.onground & np.isfinite(raw.altitude_ft)
    r = raw.select(air)
    r = r.select(np.lexsort((r.time_s, r.icao24)))
    same_ac = r.icao24[1:] == r.icao24[:-1]
    repeats = same_ac & (np.diff(r.latitude_deg) == 0) & (np.diff(r.longitude_deg) == 0)
    assert report["stale"] == np.count_nonzero(repeats)
    assert report["altitude_bounds"] + report["altitude_outlier"] > 0
    same = traffic.segment[1:] == traffic.segment[:-1]
    assert np.all(np.diff(traffic.time_s)[same] <= 20.0)
    assert np.all(np.any(np.diff(traffic.ecef, axis=0)[same] != 0, axis=1))
    assert traffic.height_m.max() < 60000 * adsb.FEET
    # within a segment, altitude steps stay physical (< 300 m between reports <= 20 s apart)
    assert np.abs(np.diff(traffic.height_m)[same]).max() < 300.0
    assert traffic.n_aircraft > 100


def test_paris_scenario_plots_lie_on_the_adsb_tracks():
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    cfg = load_scenario(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "paris-adsb.yaml")
    cfg.duration_s = 900.0
    scn = simulate(cfg, seed=1)
    assert scn.start_time_s == pytest.approx(scn.traffic.time_s.min())
    tgt = np.flatnonzero(scn.plots.truth_id >= 0)
    assert len(np.unique(scn.plots.truth_id[tgt])) > 10
    pick = tgt[:: max(1, len(tgt) // 40)]
    for row in pick:  # loop over a few sampled plots only
        pos = adsb.interpolate(scn.traffic, scn.plots.truth_id[row], [scn.true_time_s[row]])
        assert np.allclose(pos[0], scn.true_ecef[row], atol=1e-6)
