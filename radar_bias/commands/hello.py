"""``radar-bias hello``: the smallest end-to-end check of the ROS side.

Starts ``demo_talker`` (publishes a RadarSiteArray and PlotBatch messages) and
``demo_listener`` (receives and prints them) as two processes on a private DDS domain.
"""
from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys


def add_parser(sub):
    p = sub.add_parser("hello", help="publish sites and plots in one process, print them in another")
    p.add_argument("--plots", type=int, default=500, help="plots per batch")
    p.add_argument("--batches", type=int, default=3)
    p.set_defaults(func=run)


def _exe(name):
    return shutil.which(name) or name


def run(args) -> int:
    env = os.environ.copy()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(101, 200)))
    listener = subprocess.Popen([sys.executable, _exe("demo_listener"), "--ros-args", "-p",
                                 f"count:={args.batches}"], env=env)
    talker = subprocess.Popen([sys.executable, _exe("demo_talker"), "--ros-args",
                               "-p", f"n_plots:={args.plots}", "-p", f"n_batches:={args.batches}",
                               "-p", "period_s:=0.2"], env=env, stderr=subprocess.DEVNULL)
    try:
        code = listener.wait(timeout=60)
    except subprocess.TimeoutExpired:
        print("hello: nothing received within 60 s", file=sys.stderr)
        code = 1
    finally:
        for p in (listener, talker):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
    return code
