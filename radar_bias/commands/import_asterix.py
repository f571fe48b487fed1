"""``radar-bias import FILE... --out BAG [--sites SITES.yaml] [--date YYYY-MM-DD]``

Reads ASTERIX recordings — raw block files (data blocks back to back) or pcap captures of
the UDP feed — and writes a contract bag: ``/radar/sites`` and one ``/radar/<id>/plots``
per antenna sector, plus ``/asterix/<id>/records`` (the original CAT048 records of each
batch, internal) unless ``--no-records``. Prints per radar the records, plots, the shares
of report types (PSR, SSR, Mode S), the scan period found, the time span and the records
rejected by reason (radar_bias/io/asterix/errors.py lists the reasons).
"""
from __future__ import annotations

import datetime as _dt
import json
import shutil
import sys
from pathlib import Path


def add_parser(subparsers):
    p = subparsers.add_parser("import", help="ASTERIX block files or pcap -> contract bag",
                              description=__doc__)
    p.add_argument("files", nargs="+", metavar="FILE", help="raw ASTERIX block file or pcap capture")
    p.add_argument("--out", required=True, metavar="BAG", help="rosbag2 directory to write (must not exist)")
    p.add_argument("--sites", metavar="SITES.yaml", default=None,
                   help="SAC/SIC -> radar id, position and noise (radar_bias/io/asterix/sites.py)")
    p.add_argument("--date", default=None, metavar="YYYY-MM-DD",
                   help="UTC date of the records (block files carry none; pcap stamps give it)")
    p.add_argument("--sectors", type=int, default=8, help="batches per scan for radars without CAT034 (default 8)")
    p.add_argument("--reorder-s", type=float, default=1.0, help="reorder buffer per radar [s of data]")
    p.add_argument("--no-records", action="store_true", help="leave the original records out of the bag")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--json", metavar="FILE", default=None, help="write the summary as JSON")
    p.set_defaults(func=run)
    return p


def import_files(files, sites_path=None, date=None, sectors=8, reorder_s=1.0, keep_records=True):
    """Decode ``files`` in order: (batches [OutBatch], summary dict, SiteTable)."""
    from radar_bias.io.asterix.pcap import read_capture
    from radar_bias.io.asterix.sites import SiteTable
    from radar_bias.io.asterix.stream import AsterixDecoder, DecoderConfig, scan_period_s
    import numpy as np

    sites = SiteTable.load(sites_path) if sites_path else SiteTable()
    dec = AsterixDecoder(sites, DecoderConfig(date=date, sectors_per_scan=sectors, reorder_s=reorder_s,
                                              keep_records=keep_records, keep_adsb=True))
    batches, skipped = [], {}
    for f in files:
        d = read_capture(f)
        for k, v in d.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
        # a capture goes in slices of datagrams (bounded memory per step, as live)
        step = 2000
        for a in range(0, len(d.bounds), step):
            part = type(d)(data=d.data, bounds=d.bounds[a:a + step], time_s=d.time_s[a:a + step])
            batches += dec.feed(part)
    batches += dec.flush()
    summary = dec.summary()
    summary["packets_skipped"] = skipped
    for rid, info in summary["radars"].items():
        mine = [b for b in batches if b.radar_id == rid and len(b)]
        if mine:
            t = np.concatenate([b.time_s for b in mine])
            a = np.concatenate([b.target_address for b in mine])
            info["scan_period_s"] = scan_period_s(t, a)
            info["batches"] = len(mine)
        else:
            info["scan_period_s"], info["batches"] = None, 0
    # sites: the period shown by the data where the file gave none (CAT034 I041 first)
    for (sac, sic), e in list(sites.entries.items()):
        info = summary["radars"].get(e.radar_id)
        if info and not e.scan_period_given:
            period = info.get("rotation_period_s") or info.get("scan_period_s")
            if period:
                sites.set_scan_period(sac, sic, period)
    if 21 in summary["records"]:
        adsb = [r for r, _ in dec.adsb]
        summary["cat021"] = {"records": int(sum(len(r) for r in adsb)),
                             "addresses": int(len(np.unique(np.concatenate([r.address for r in adsb])))) if adsb else 0}
    return batches, summary, sites


def _fmt_time(t):
    if t is None:
        return "-"
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def print_summary(summary, out=sys.stdout):
    print(f"datagrams {summary['datagrams']}, blocks {summary['blocks']}, records by category "
          + ", ".join(f"CAT{int(k):03d} {v}" for k, v in sorted(summary['records'].items(), key=lambda x: int(x[0]))),
          file=out)
    if summary.get("cat021"):
        print(f"CAT021 (ADS-B, not written as plots): {summary['cat021']['records']} records, "
              f"{summary['cat021']['addresses']} addresses", file=out)
    rej = {k: v for k, v in summary["rejected"].items()}
    print("rejected (all radars): " + (", ".join(f"{k} {v}" for k, v in sorted(rej.items())) or "none"), file=out)
    for rid, info in summary["radars"].items():
        types = info["report_types"]
        n = max(info["plots"], 1)
        psr = types.get("PSR", 0)
        ssr = types.get("SSR", 0) + types.get("SSR+PSR", 0)
        modes = sum(v for k, v in types.items() if k.startswith("Mode S"))
        combined = types.get("SSR+PSR", 0) + types.get("Mode S all-call+PSR", 0) + types.get("Mode S roll-call+PSR", 0)
        period = info.get("rotation_period_s") or info.get("scan_period_s")
        src = "CAT034 I041" if info.get("rotation_period_s") else "Mode S revisits"
        span = (info["last_s"] - info["first_s"]) if info["first_s"] is not None else 0.0
        print(f"{rid} (SAC {info['sac']} SIC {info['sic']}): {info['records']} records, {info['plots']} plots "
              f"in {info['batches']} batches; PSR-only {100 * psr / n:.1f}%, SSR {100 * ssr / n:.1f}%, "
              f"Mode S {100 * modes / n:.1f}% (with a PSR plot {100 * combined / n:.1f}%); scan period "
              + (f"{period:.3f} s ({src})" if period else "not found")
              + f"; {_fmt_time(info['first_s'])} .. {_fmt_time(info['last_s'])} UTC ({span:.1f} s); rejected "
              + (", ".join(f"{k} {v}" for k, v in sorted(info["rejected"].items()) if v) or "none")
              + ("" if info["site"] else "  [no position: add it to --sites]"), file=out)
    for w in summary.get("warnings", []):
        print(f"warning: {w}", file=out)


def run(args) -> int:
    from radar_bias.io.asterix.errors import AsterixError
    from radar_bias.io.bag import asterix_records_msg, serialize, typestore, ASTERIX_RECORDS, write_contract_bag

    out = Path(args.out)
    if out.exists():
        if not args.force:
            print(f"radar-bias import: {out} exists (use --force to replace it)", file=sys.stderr)
            return 1
        shutil.rmtree(out)
    try:
        batches, summary, sites = import_files(args.files, args.sites, args.date, args.sectors,
                                               args.reorder_s, keep_records=not args.no_records)
    except AsterixError as exc:
        print(f"radar-bias import: {exc}", file=sys.stderr)
        return 2
    print_summary(summary)
    site_list = sites.sites()
    batches = [b for b in batches if len(b)]
    if not batches:
        print("radar-bias import: no plots to write", file=sys.stderr)
        return 1
    store = typestore()
    records = None
    if not args.no_records:
        records = [serialize(asterix_records_msg(b.radar_id, b.stamp_s, b.records, b.record_end, b.trailer,
                                                 store=store), ASTERIX_RECORDS, store) for b in batches]
    counts = write_contract_bag(out, site_list, [(b.radar_id, b.arrays()) for b in batches],
                                storage=args.storage, records=records,
                                custom={"radar_bias/source": json.dumps([str(f) for f in args.files]),
                                        "radar_bias/asterix_summary": json.dumps(summary, default=str)})
    n = sum(v for k, v in counts.items() if k.endswith("/plots"))
    print(f"{out}: {len(site_list)} sites, {n} plot batches, {sum(len(b) for b in batches)} plots")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1, default=str))
    return 0
