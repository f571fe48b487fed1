"""Test-wide environment: DDS stays on loopback and every run has its own domain.

Set before anything imports rclpy, so in-process nodes and the subprocesses that tests
start (which inherit os.environ) all use them.
"""
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if "RADAR_BIAS_TEST_DOMAIN" not in os.environ:
    # one domain per pytest run, so that parallel runs on this machine do not hear each other
    os.environ["RADAR_BIAS_TEST_DOMAIN"] = str(random.SystemRandom().randint(1, 100))
os.environ["ROS_DOMAIN_ID"] = os.environ["RADAR_BIAS_TEST_DOMAIN"]


@pytest.fixture(scope="session")
def small_bag(tmp_path_factory):
    """config/scenarios/small.yaml simulated once per run (tests only read it)."""
    out = tmp_path_factory.mktemp("bags") / "small"
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", "config/scenarios/small.yaml",
                    "--out", str(out)], cwd=Path(__file__).resolve().parents[1], check=True,
                   capture_output=True)
    return out


REPO = Path(__file__).resolve().parents[1]
# Real ASTERIX recordings are not part of the product (no licence to redistribute them):
# they sit beside the repository on the development machines, and only this fixture reads them.
ASTERIX_DIR = REPO.parent / "shared" / "data" / "asterix"


@pytest.fixture(scope="session")
def asterix_recordings():
    """Folder of the real ASTERIX recordings (``../shared/data/asterix/``), or skip."""
    if not ASTERIX_DIR.is_dir():
        pytest.skip(f"real ASTERIX recordings not present ({ASTERIX_DIR} is absent: they are "
                    "validation data beside the repository, not part of it)")
    return ASTERIX_DIR


@pytest.fixture(scope="module")
def ros():
    """rclpy initialised for the in-process node tests of a module."""
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()
