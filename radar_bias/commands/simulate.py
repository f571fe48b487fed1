"""``radar-bias simulate SCENARIO.yaml --out DIR``: simulate a scenario into a rosbag2 bag."""
from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path


def add_parser(subparsers):
    p = subparsers.add_parser("simulate", help="simulate radars with known biases into a scenario bag",
                              description=__doc__)
    p.add_argument("scenario", help="scenario YAML file (see config/scenarios/)")
    p.add_argument("--out", required=True, help="output rosbag2 directory (must not exist)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the file's seed)")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--asterix", metavar="FILE", default=None,
                   help="also write the scenario as ASTERIX CAT048 + CAT034: a pcap capture if FILE "
                        "ends in .pcap, else a raw block file; its sites file beside it (FILE.sites.yaml)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from radar_bias.io.bag import write_scenario_bag
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate

    out = Path(args.out)
    if out.exists():
        if not args.force:
            print(f"radar-bias simulate: {out} exists (use --force to replace it)", file=sys.stderr)
            return 1
        shutil.rmtree(out)
    t0 = time.perf_counter()
    try:
        config = load_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        print(f"radar-bias simulate: {args.scenario}: {exc}", file=sys.stderr)
        return 2
    seed = config.seed if args.seed is None else args.seed
    scenario = simulate(config, seed=seed)
    write_scenario_bag(out, scenario, storage=args.storage, seed=seed)
    counts = [int((scenario.plots.radar == i).sum()) for i in range(len(scenario.sites))]
    per_radar = " ".join(f"{s.radar_id}={n}" for s, n in zip(scenario.sites, counts))
    print(f"{out}: {config.name} seed {seed}, {sum(counts)} plots ({per_radar}), "
          f"{scenario.end_time_s - scenario.start_time_s:.0f} s simulated in "
          f"{time.perf_counter() - t0:.1f} s")
    if args.asterix:
        write_asterix(scenario, args.asterix)
    return 0


def write_asterix(scenario, path) -> None:
    import datetime as dt

    import yaml

    from radar_bias.sim import asterix
    datagrams, dropped = asterix.scenario_datagrams(scenario)
    path = Path(path)
    if path.suffix == ".pcap":
        asterix.write_pcap_file(path, datagrams)
    else:
        asterix.write_block_file(path, datagrams)
    sites = path.with_name(path.name + ".sites.yaml")
    sites.write_text(yaml.safe_dump(asterix.sites_document(scenario), sort_keys=False))
    day = dt.datetime.fromtimestamp(scenario.start_time_s, dt.timezone.utc).date().isoformat()
    print(f"{path}: {len(datagrams)} datagrams of CAT048 + CAT034 (sites: {sites}; date {day}"
          + (f"; {dropped['beyond_256_nm']} plots beyond 256 NM left out" if dropped["beyond_256_nm"] else "")
          + ")")
