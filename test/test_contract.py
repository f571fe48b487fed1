"""The messages match the contract in docs/design.md (scripts/check_contract), and the
check fails when one field differs."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_check_contract_passes():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_contract")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.strip().endswith("contract: ok")


def test_check_contract_catches_a_difference(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "msg_defs" / "msg").mkdir(parents=True)
    (tmp_path / "docs" / "design.md").write_text((ROOT / "docs" / "design.md").read_text())
    for p in (ROOT / "msg_defs" / "msg").glob("*.msg"):
        (tmp_path / "msg_defs" / "msg" / p.name).write_text(p.read_text())
    site = tmp_path / "msg_defs" / "msg" / "RadarSite.msg"
    site.write_text(site.read_text().replace("float64 height_m", "float32 height_m"))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_contract"), str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 1 and "RadarSite.msg" in out.stdout
    assert "contract: 1 message(s) differ" in out.stdout
