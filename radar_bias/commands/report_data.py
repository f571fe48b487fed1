"""``radar-bias report-data BAG [--out DIR]``: what a real recording says about its radars.

BAG is written by ``radar-bias import`` (with the original records, the default). Writes
DIR/report.md, report.json and pictures: records by report type, scan period, site
monitors (noise at a fixed transponder), the tracking chain's association purity and
completeness against the Mode S addresses (addresses stripped), measurement noise per range
band against the EUROCONTROL limits, PSR-SSR differences (I130). See
radar_bias/evaluation/data_report.py.
"""
from __future__ import annotations

import sys


def add_parser(subparsers):
    p = subparsers.add_parser("report-data", help="real-data report of an imported ASTERIX recording",
                              description=__doc__)
    p.add_argument("bag", help="bag written by radar-bias import")
    p.add_argument("--out", default="report-data", help="output directory (default report-data/)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from radar_bias.evaluation.data_report import build_data_report
    try:
        res = build_data_report(args.bag, args.out)
    except (ValueError, OSError) as exc:
        print(f"radar-bias report-data: {exc}", file=sys.stderr)
        return 2
    for rid, info in res["radars"].items():
        a = info["association_without_addresses"]
        print(f"{rid}: {info['plots']} plots, scan period {info['scan_period_s']} s; association without "
              f"addresses: purity {a['purity']:.4f}, completeness {a['completeness']:.4f}")
        for m in info["site_monitors"]:
            print(f"  site monitor {m['address']:06X} at {m['range_m'] / 1852:.3f} NM {m['azimuth_deg']:.2f} deg: "
                  f"range sigma {m['range_sigma_m']:.1f} m, azimuth sigma {m['azimuth_sigma_deg']:.4f} deg "
                  f"({m['plots']} plots)")
        for b in info["noise_by_range_band"]:
            rs = "n/a (no altitude)" if b["range_sigma_m"] is None else f"{b['range_sigma_m']:.1f} m"
            print(f"  {b['band_nm'][0]:.0f}-{b['band_nm'][1]:.0f} NM: range sigma {rs}, "
                  f"azimuth sigma {b['azimuth_sigma_deg']:.4f} deg ({b['plots']} plots)")
        ps = info.get("psr_ssr")
        if ps and ps["plots"]:
            print(f"  PSR-SSR ({ps['plots']} plots): range {ps['range_mean_m']:.1f} +- {ps['range_sigma_m']:.1f} m, "
                  f"azimuth {ps['azimuth_mean_deg']:.4f} +- {ps['azimuth_sigma_deg']:.4f} deg")
    print(f"{args.out}/report.md")
    return 0
