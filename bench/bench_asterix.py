"""Benchmark of the ASTERIX CAT048 reader: prints JSON.

Decodes a CAT048 stream with the vectorised fast path (``io.asterix.cat048.decode``:
block framing, FSPEC layout, items) and, in the same run, a sample of it with libasterix
(the independent decoder the tests check against); reports records/s of both, the ratio,
and the whole reader to plot batches (``stream.AsterixDecoder``: time, units, sectors)
with its peak memory. CPU time of this process (``time.process_time``), best of
``--repeat``; pin it to one core for a per-core figure:

    scripts/run taskset -c 0 python bench/bench_asterix.py [--file BLOCKFILE --date YYYY-MM-DD]

Without ``--file`` the stream is synthetic (one radar, 44,000 Mode S plots with I010,
I140, I020, I040, I070, I090, I130, I220, I161, 8 records a block as a live feed sends).
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def synthetic_stream(n=44_000, per_block=8, seed=1):
    from radar_bias.io.asterix import cat048
    from radar_bias.io.asterix.blocks import write_block
    rng = np.random.default_rng(seed)
    t = 8 * 3600.0 + np.sort(rng.uniform(0, n / 12.0, n))
    tod = np.round(t * 128).astype(np.int64)
    theta = np.round((t / 4.0 % 1.0) * 65536).astype(np.int64) % 65536
    yes = np.ones(n, bool)
    rec, lens = cat048.encode(20, 129, tod, rng.integers(50, 60 * 256, n), theta, 5,
                              fl_raw=(rng.integers(0, 1600, n), yes), address=(rng.integers(1, 1 << 24, n), yes),
                              track_number=(rng.integers(1, 4096, n), yes),
                              mode3a=(rng.integers(0, 4096, n), yes),
                              rpd=(rng.integers(-20, 20, n), yes), apd=(rng.integers(-20, 20, n), yes))
    ends = np.cumsum(lens)
    starts = ends - lens
    return b"".join(write_block(48, rec[starts[a]:ends[min(a + per_block, n) - 1]])
                    for a in range(0, n, per_block)), "2024-05-14", "synthetic"


def cpu(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default=None, help="raw CAT048 block file (default: synthetic)")
    ap.add_argument("--date", default=None, help="UTC date of the file's records")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--oracle-records", type=int, default=3000, help="records decoded by libasterix")
    args = ap.parse_args(argv)
    from radar_bias.io.asterix import blocks as B
    from radar_bias.io.asterix import cat048
    from radar_bias.io.asterix.errors import Rejects
    from radar_bias.io.asterix.sites import SiteTable
    from radar_bias.io.asterix.stream import AsterixDecoder, DecoderConfig

    if args.file:
        data, date, source = Path(args.file).read_bytes(), args.date or "2000-01-01", args.file
    else:
        data, date, source = synthetic_stream()

    def fast():
        buf = B.padded(data)
        blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
        return cat048.decode(buf, blocks.select(blocks.category == 48))

    fast_s, rec = cpu(fast, args.repeat)
    n = len(rec)
    sites = SiteTable.from_dict({"sites": [{"sac": int(s // 256), "sic": int(s % 256), "latitude_deg": 41.3,
                                            "longitude_deg": 2.1}
                                           for s in np.unique(rec.sac * 256 + rec.sic)]})

    def reader():
        dec = AsterixDecoder(sites, DecoderConfig(date=date))
        return dec.feed([(data, None)]) + dec.flush()

    reader_s, batches = cpu(reader, max(1, args.repeat // 2))
    tracemalloc.start()
    reader()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    # libasterix on the first records (the same bytes), one block at a time as its API reads
    from asterix.base import Bits, RawDatablock
    import asterix.generated as gen
    buf = B.padded(data)
    blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
    spans = [bytes(buf[a:e]) for a, e in zip(blocks.start, blocks.end)]
    spec = gen.Cat_048_1_31
    t0, k = time.process_time(), 0
    for block in spans:
        for db in RawDatablock.parse(Bits.from_bytes(block)):
            recs = spec.cv_uap.parse(db.get_raw_records())
            for r in recs:          # read the items the pipeline uses, as the fast path does
                r.get_item("140"), r.get_item("040"), r.get_item("090"), r.get_item("220")
            k += len(recs)
        if k >= args.oracle_records:
            break
    lib_s = time.process_time() - t0
    fast_rate, lib_rate = n / fast_s, k / lib_s
    print(json.dumps({
        "source": source, "records": n, "blocks": len(blocks),
        "fast_path": {"cpu_s": round(fast_s, 4), "records_per_s": round(fast_rate)},
        "libasterix": {"records": k, "cpu_s": round(lib_s, 4), "records_per_s": round(lib_rate)},
        "ratio_fast_to_libasterix": round(fast_rate / lib_rate, 1),
        "reader_to_batches": {"cpu_s": round(reader_s, 4), "records_per_s": round(n / reader_s),
                              "batches": len(batches), "plots": int(sum(len(b) for b in batches)),
                              "peak_traced_mib": round(peak / 2**20, 1)},
        "max_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }, indent=1))


if __name__ == "__main__":
    main()
