"""The ASTERIX reader on the real recordings (../shared/data/asterix/, through the
``asterix_recordings`` fixture: skipped where absent): every record decoded equal by the
fast path and by libasterix, the import of each file, and 10,000 mutations of real blocks."""
from __future__ import annotations

import numpy as np
import pytest

from radar_bias.io.asterix import blocks as B
from radar_bias.io.asterix import cat021, cat034, cat048
from radar_bias.io.asterix.errors import Rejects
from radar_bias.io.asterix.pcap import read_capture

BCN = "barcelona-2023-05-02-0800-cat048.ast"
CROATIA = "croatia-cat034-cat048.pcap"
ADSB = "barcelona-adsb-cat021.ast"
BCN_SITES = {"sites": [{"sac": 20, "sic": 129, "radar_id": "BCN", "latitude_deg": 41.30070233,
                        "longitude_deg": 2.1020582, "height_m": 27.257}]}


def _oracle_check(buf, blocks, module, spec, values):
    """Every record of ``blocks``: each item's bytes as located by the fast path equal
    libasterix's, and the named values equal libasterix's reading of them."""
    base = pytest.importorskip("asterix.base")
    r = module.decode(buf, blocks)
    lens = B.item_lengths(buf, r.layout)
    k = 0
    for bi in range(len(blocks)):
        block = bytes(buf[blocks.start[bi]:blocks.end[bi]])
        for db in base.RawDatablock.parse(base.Bits.from_bytes(block)):
            records = spec.cv_uap.parse(db.get_raw_records())
            assert not isinstance(records, ValueError)
            for rec in records:
                assert r.layout.block[k] == bi
                for j, item in enumerate(module.UAP.items):
                    if item is None:
                        continue
                    theirs = rec.get_item(item.name)
                    o = r.layout.offset[k, j]
                    assert (theirs is None) == (o < 0), (k, item.name)
                    if theirs is not None:
                        assert bytes(buf[o:o + lens[k, j]]) == theirs.unparse().to_bytes(), (k, item.name)
                for name, (mine, read) in values.items():
                    theirs = read(rec)
                    if theirs is not None:
                        assert getattr(r, mine)[k] == theirs, (k, name)
                k += 1
    assert k == len(r)
    return r


def _sub(rec, item, sub):
    it = rec.get_item(item)
    return None if it is None else it.variation.get_item(sub).variation.content.as_uint()


CAT048_VALUES = {
    "SAC": ("sac", lambda rec: _sub(rec, "010", "SAC")),
    "SIC": ("sic", lambda rec: _sub(rec, "010", "SIC")),
    "TOD": ("tod_raw", lambda rec: rec.get_item("140") and rec.get_item("140").as_uint()),
    "RHO": ("rho_raw", lambda rec: _sub(rec, "040", "RHO")),
    "THETA": ("theta_raw", lambda rec: _sub(rec, "040", "THETA")),
    "TYP": ("typ", lambda rec: rec.get_item("020") and rec.get_item("020").variation.get_item("TYP")
            .variation.content.as_uint()),
    "ADDR": ("address", lambda rec: rec.get_item("220") and rec.get_item("220").as_uint()),
    "MODE3A": ("mode3a", lambda rec: _sub(rec, "070", "MODE3A")),
}


def _frame(data):
    buf = B.padded(data)
    rej = Rejects()
    return buf, B.frame_blocks(buf, [(0, len(data))], rej), rej


def test_barcelona_cat048_every_record_equal_to_libasterix(asterix_recordings):
    gen = pytest.importorskip("asterix.generated")
    buf, blocks, rej = _frame((asterix_recordings / BCN).read_bytes())
    assert not rej and len(blocks) == 44085
    r = _oracle_check(buf, blocks, cat048, gen.Cat_048_1_31, CAT048_VALUES)
    assert len(r) == 44085 and not r.layout.rejects
    assert set(np.unique(r.sac * 256 + r.sic)) == {20 * 256 + 129}


def test_croatia_pcap_cat048_and_cat034_equal_to_libasterix(asterix_recordings):
    gen = pytest.importorskip("asterix.generated")
    cap = read_capture(asterix_recordings / CROATIA)
    assert len(cap) == 100
    buf = B.padded(cap.data)
    blocks = B.frame_blocks(buf, cap.bounds, Rejects())
    r48 = _oracle_check(buf, blocks.select(blocks.category == 48), cat048, gen.Cat_048_1_31, CAT048_VALUES)
    r34 = _oracle_check(buf, blocks.select(blocks.category == 34), cat034, gen.Cat_034_1_29, {
        "TYP": ("message_type", lambda rec: rec.get_item("000").as_uint())})
    assert len(r48) == 128 and len(r34) == 34            # every packet twice
    sics = set((r48.sac * 256 + r48.sic).tolist()) | set((r34.sac * 256 + r34.sic).tolist())
    assert sics == {25 * 256 + s for s in (11, 12, 13, 14, 201, 204, 205)}


def test_barcelona_cat021_equal_to_libasterix_and_plausible(asterix_recordings):
    gen = pytest.importorskip("asterix.generated")
    buf, blocks, _ = _frame((asterix_recordings / ADSB).read_bytes())
    sel = blocks.select(blocks.category == 21)
    r = _oracle_check(buf, sel, cat021, gen.Cat_021_2_1, {
        "ADDR": ("address", lambda rec: rec.get_item("080") and rec.get_item("080").as_uint())})
    assert len(r) == 7565
    assert len(np.unique(r.address[r.address >= 0])) == 147
    ok = np.isfinite(r.latitude_deg)
    assert ok.mean() > 0.95
    # within ADS-B reception range (600 km) of Barcelona, times within a few minutes
    from radar_bias.io.asterix.sites import ground_distance_m
    d = [ground_distance_m(41.3, 2.1, la, lo) for la, lo in zip(r.latitude_deg[ok], r.longitude_deg[ok])]
    assert max(d) < 600e3 and np.median(d) < 300e3
    tod = r.tod_raw[r.tod_raw >= 0] / 128.0
    assert 0 < np.ptp(tod) < 600


def test_import_barcelona(asterix_recordings, tmp_path):
    import yaml
    from radar_bias.cli import main
    from radar_bias.commands.import_asterix import import_files
    from radar_bias.io.bag import read_bag
    sites = tmp_path / "sites.yaml"
    sites.write_text(yaml.safe_dump(BCN_SITES))
    batches, summary, _ = import_files([asterix_recordings / BCN], sites, "2023-05-02")
    bcn = summary["radars"]["BCN"]
    assert bcn["records"] == 44085
    assert bcn["rejected"] == {"no_detection": 172}           # report type 0: coasted tracks
    assert bcn["plots"] == 44085 - 172 == sum(len(b) for b in batches)
    assert bcn["scan_period_s"] == pytest.approx(4.0, abs=0.05)
    assert bcn["first_s"] == pytest.approx(1683014400.8, abs=0.1)   # 2023-05-02 08:00:00.8 UTC
    assert bcn["last_s"] == pytest.approx(1683018000.1, abs=0.1)
    t = np.concatenate([b.time_s for b in batches])
    assert np.all(np.diff(t) >= 0)                               # per radar in time order
    addresses = np.unique(np.concatenate([b.target_address for b in batches]))
    assert len(addresses[addresses > 0]) == 177
    # the command writes the bag the estimators read
    out = tmp_path / "bcn.bag"
    assert main(["import", str(asterix_recordings / BCN), "--out", str(out), "--sites", str(sites),
                 "--date", "2023-05-02"]) == 0
    bag = read_bag(out)
    assert [s.radar_id for s in bag.sites] == ["BCN"] and len(bag.plots) == 43913
    assert np.nanmax(bag.plots.range_m) < 61 * 1852


def test_import_croatia_dedup_and_sites_from_cat034(asterix_recordings):
    from radar_bias.commands.import_asterix import import_files
    batches, summary, sites = import_files([asterix_recordings / CROATIA])
    assert summary["rejected"]["duplicate_datagram"] == 50
    assert summary["records"] == {48: 64, 34: 17}
    s12 = [s for s in sites.sites() if s.radar_id == "S25_12"][0]
    assert s12.latitude_deg == pytest.approx(43.571, abs=1e-3)
    assert s12.longitude_deg == pytest.approx(16.406, abs=1e-3)
    assert s12.height_m == pytest.approx(780, abs=1)
    assert sum(len(b) for b in batches) == summary["radars"]["S25_12"]["plots"] > 0
    # the other six radars send no position: their records are counted, not plotted
    total = sum(info["records"] for info in summary["radars"].values())
    assert total == 64


def test_fuzz_10000_mutations_of_real_blocks(asterix_recordings):
    from test_asterix import _fuzz_base, run_fuzz
    dgs, sites, date = _fuzz_base(asterix_recordings)
    assert run_fuzz(dgs, sites, date, seed=21) >= 10_000
