"""The real-data report (``radar-bias report-data``): on a simulated feed, whose noise is
known, the noise per range band and the association quality come out right; on the
Barcelona recording (skipped where absent), the site monitor, the scan period and the
report types are those its README states, and the radar meets the EUROCONTROL limits."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def test_noise_and_association_of_a_simulated_feed(tmp_path):
    from radar_bias.cli import main
    from radar_bias.evaluation.data_report import build_data_report
    from radar_bias.sim import asterix
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    scenario = simulate(load_scenario(REPO / "config" / "scenarios" / "small.yaml"))
    datagrams, _ = asterix.scenario_datagrams(scenario)
    cap = tmp_path / "small.pcap"
    asterix.write_pcap_file(cap, datagrams)
    sites = tmp_path / "sites.yaml"
    sites.write_text(yaml.safe_dump(asterix.sites_document(scenario)))
    bag = tmp_path / "small.bag"
    assert main(["import", str(cap), "--out", str(bag), "--sites", str(sites)]) == 0
    res = build_data_report(bag, tmp_path / "report")
    assert (tmp_path / "report" / "report.md").is_file() and (tmp_path / "report" / "A_noise.png").is_file()
    for site in scenario.sites:
        info = res["radars"][site.radar_id]
        assert info["scan_period_s"] == pytest.approx(site.scan_period_s, abs=0.01)
        for band in info["noise_by_range_band"]:
            n = band["plots"]
            if n < 200:
                continue
            # a sigma from n residuals: relative standard error 1/sqrt(2n), 3 of them, and 3 %
            # for the smoother-covariance correction (exact only for a linear smoother whose
            # model is right); the truth includes the items' quantisation (range 2.1 m,
            # azimuth 0.0016 deg, in quadrature)
            tol = 3.0 / math.sqrt(2 * n) + 0.03
            az_true = math.hypot(math.degrees(site.azimuth_sigma_rad), 0.0016)
            assert band["azimuth_sigma_deg"] == pytest.approx(az_true, rel=tol), (site.radar_id, band)
            if site.reports_altitude:
                r_true = math.hypot(site.range_sigma_m, 2.1)
                assert band["range_sigma_m"] == pytest.approx(r_true, rel=tol), (site.radar_id, band)
            else:
                assert band["range_sigma_m"] is None
        a = info["association_without_addresses"]
        if site.reports_altitude:
            assert a["purity"] > 0.99 and a["completeness"] > 0.98, (site.radar_id, a)
        assert info["site_monitors"] == []


def test_barcelona_report(asterix_recordings, tmp_path):
    from radar_bias.cli import main
    from radar_bias.evaluation.data_report import AZIMUTH_LIMIT_DEG, RANGE_LIMIT_M, build_data_report
    bag = tmp_path / "bcn.bag"
    assert main(["import", str(asterix_recordings / "barcelona-2023-05-02-0800-cat048.ast"), "--out", str(bag),
                 "--sites", str(REPO / "config" / "asterix" / "sites.yaml"), "--date", "2023-05-02"]) == 0
    res = build_data_report(bag, tmp_path / "report")
    info = res["radars"]["BCN"]
    assert sum(info["report_types"].values()) == 44085 and info["report_types"]["no detection"] == 172
    assert info["scan_period_s"] == pytest.approx(4.0, abs=0.02)
    # the README: a site monitor, address 344045, at about 4.418 NM, 258.99 deg
    (mon,) = info["site_monitors"]
    assert mon["address"] == 0x344045
    assert mon["range_m"] / 1852 == pytest.approx(4.418, abs=0.005)
    assert mon["azimuth_deg"] == pytest.approx(258.99, abs=0.02)
    assert mon["azimuth_sigma_deg"] < AZIMUTH_LIMIT_DEG and mon["range_sigma_m"] < RANGE_LIMIT_M
    a = info["association_without_addresses"]
    assert a["purity"] > 0.9 and a["completeness"] > 0.85, a
    bands = info["noise_by_range_band"]
    assert len(bands) >= 4 and all(b["range_ok"] and b["azimuth_ok"] for b in bands), bands
    ps = info["psr_ssr"]
    assert ps["plots"] > 28000 and abs(ps["range_mean_m"]) < 0.5 * 1852 and abs(ps["azimuth_mean_deg"]) < 1.0
    assert np.isfinite(ps["range_sigma_m"]) and np.isfinite(ps["azimuth_sigma_deg"])
