"""``radar-bias``: the product's command line.

Each subcommand lives in its own module under ``radar_bias/commands/`` and exposes
``add_parser(subparsers)`` (which registers the subcommand and sets ``func``). Modules are
imported lazily so that ``radar-bias simulate`` never imports rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand name -> module under radar_bias.commands
COMMANDS = {
    "simulate": "simulate",
    "import": "import_asterix",
    "asterix-send": "asterix_send",
    "report-data": "report_data",
    "estimate": "estimate",
    "evaluate": "evaluate",
    "tune": "tune",
    "pipeline": "pipeline",
    "chaos": "chaos",
    "param": "param",
    "demo": "demo",
    "hello": "hello",
}

# Offline number crunching: the estimators and the CRLB make many small dense products (per
# aircraft, per track segment), for which OpenBLAS's thread pool costs more than it gains:
# `radar-bias estimate` on the 12-radar hour took twice the CPU time with the default
# threads on this 2-core machine. One BLAS thread unless the user chose otherwise; set
# before numpy is first imported (the command modules import it lazily).
SINGLE_BLAS_THREAD = ("simulate", "estimate", "evaluate", "tune")
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="radar-bias", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = argv[0] if argv and not argv[0].startswith("-") else None
    if wanted in SINGLE_BLAS_THREAD and "numpy" not in sys.modules:
        for var in BLAS_THREAD_VARIABLES:
            os.environ.setdefault(var, "1")
    for name, module in COMMANDS.items():
        if wanted is not None and name != wanted:
            sub.add_parser(name)
            continue
        try:
            mod = importlib.import_module(f"radar_bias.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"radar_bias.commands.{module}":
                continue  # not built yet
            raise
        mod.add_parser(sub)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
