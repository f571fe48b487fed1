"""End to end over ASTERIX: small.yaml simulated, sent as CAT048 + CAT034 over loopback UDP
(127.0.0.1 only, bounded in count and time) to ``radar-bias pipeline --asterix-in``; the
final estimates equal those of the scenario bag within a fraction of the CRLB, and the
stream ``asterix_out`` sends back (to 127.0.0.1) decodes to the corrected plots the
pipeline recorded, every other item as received."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_helpers import ROOT, require_ros, stop_session, wait_for

require_ros()

from radar_bias.io.asterix import blocks as B  # noqa: E402
from radar_bias.io.asterix import cat048  # noqa: E402
from radar_bias.io.asterix.errors import Rejects  # noqa: E402
from radar_bias.io.bag import iter_raw, typestore  # noqa: E402
from radar_bias.model.types import BIAS_PARAMETERS  # noqa: E402

# the ASTERIX round trip quantises range to 1/256 NM (sigma 2.1 m), azimuth to 360/2^16 deg,
# time to 1/128 s, altitude to 1/4 FL: about 5 % of the radars' noise (35-60 m, 0.05-0.075
# deg), so the estimates move by a few hundredths of their sigma; 0.5 sigma leaves a margin
# of ten for the different association such noise can cause
TOLERANCE_SIGMA = 0.5


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def feed(tmp_path_factory):
    """The scenario, its bag's offline estimate and its ASTERIX datagrams and sites file."""
    from radar_bias.io.bag import write_scenario_bag
    from radar_bias.sim import asterix
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    tmp = tmp_path_factory.mktemp("asterix_e2e")
    scenario = simulate(load_scenario(Path(ROOT) / "config" / "scenarios" / "small.yaml"))
    bag = tmp / "small.bag"
    write_scenario_bag(bag, scenario)
    js = tmp / "offline.json"
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "estimate", str(bag), "--method", "parametric",
                    "--json", str(js)], cwd=ROOT, check=True, capture_output=True)
    datagrams, dropped = asterix.scenario_datagrams(scenario)
    assert dropped["beyond_256_nm"] == 0
    sites = tmp / "sites.yaml"
    sites.write_text(yaml.safe_dump(asterix.sites_document(scenario)))
    # the same feed imported offline: the plots asterix_in publishes
    cap = tmp / "small.pcap"
    asterix.write_pcap_file(cap, datagrams)
    imported = tmp / "imported.bag"
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "import", str(cap), "--out", str(imported),
                    "--sites", str(sites), "--date", "2024-05-14"], cwd=ROOT, check=True, capture_output=True)
    return {"tmp": tmp, "datagrams": datagrams, "sites": sites, "offline": json.loads(js.read_text()),
            "n_plots": len(scenario.plots), "imported": imported}


def test_pipeline_from_asterix_in_to_asterix_out(feed):
    tmp = feed["tmp"]
    in_port, out_port = _free_port(), _free_port()
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", out_port))
    receiver.settimeout(0.2)
    received, stop = [], threading.Event()

    def drain():
        while not stop.is_set():
            try:
                received.append(receiver.recv(65535))
            except socket.timeout:
                pass

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()
    out = tmp / "record"
    # the bag's estimates as the estimator's saved state: the corrector applies them from
    # the first batch, so asterix_out sends corrected records throughout
    state = tmp / "state.json"
    state.write_text(json.dumps({"method": "parametric", "saved_unix_s": time.time(),
                                 "estimates": [e for e in feed["offline"]["estimates"] if e["valid"]]}))
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--asterix-in", f"127.0.0.1:{in_port}",
           "--asterix-out", f"127.0.0.1:{out_port}", "--sites", str(feed["sites"]), "--date", "2024-05-14",
           "--asterix-idle-end-s", "3", "--record", str(out), "--timeout", "240",
           "--state-file", str(state)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        log = Path(str(out) + ".logs") / "asterix_in.log"
        wait_for(lambda: log.is_file() and "listening on" in log.read_text(), 60.0)
        from radar_bias.sim.asterix import send
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            # 30x real time: the 15 minutes in 30 s (a burst of the whole feed at once loads a
            # shared 2-core machine beyond what this test is about)
            n = send(tx, ("127.0.0.1", in_port), feed["datagrams"], rate=30.0, max_seconds=90.0)
        assert n == len(feed["datagrams"])
        text, _ = proc.communicate(timeout=240)
    finally:
        stop_session(proc)
        time.sleep(0.5)
        stop.set()
        thread.join(2.0)
        receiver.close()
    assert proc.returncode == 0, text[-3000:]

    # estimates: those of the scenario bag within TOLERANCE_SIGMA of the CRLB
    store = typestore()
    last = None
    for _, mt, _, raw in iter_raw(out, ["/bias/estimates"]):
        last = store.deserialize_cdr(raw, mt)
    live = {e.radar_id: e for e in last.estimates}
    offline = {e["radar_id"]: e for e in feed["offline"]["estimates"]}
    status = {}
    for _, mt, _, raw in iter_raw(out, ["/diagnostics"]):
        for st in store.deserialize_cdr(raw, mt).status:
            status[st.name] = {kv.key: kv.value for kv in st.values}
    print({k: v for k, v in status.get("radar_bias/estimator", {}).items() if not k.endswith("_per_s")})
    ain = status["radar_bias/asterix_in"]
    assert int(ain["plots"]) == feed["n_plots"], ain
    assert not [k for k in ain if k.startswith("rejected_")], ain
    sigma = {e["radar_id"]: e["sigma"] for e in feed["offline"]["crlb"]["radars"]}
    z = {(rid, name): (getattr(live[rid], name) - ref[name]) / sigma[rid][name]
         for rid, ref in offline.items() for name in BIAS_PARAMETERS}
    for rid, ref in offline.items():
        assert live[rid].valid == ref["valid"]
    print("live (ASTERIX) - bag estimate, CRLB sigmas:", {k: round(v, 3) for k, v in z.items()})
    assert max(abs(v) for v in z.values()) < TOLERANCE_SIGMA, {k: round(v, 3) for k, v in z.items()}

    # asterix_out's stream decodes to the recorded corrected plots, record by record
    corrected, raw_plots = {}, {}
    for topic, mt, _, raw in iter_raw(out):
        if topic.endswith("/plots_corrected"):
            m = store.deserialize_cdr(raw, mt)
            corrected.setdefault(m.radar_id, []).append(m)
    # the plots as asterix_in published them (the corrector's input), in the same order
    for topic, mt, _, raw in iter_raw(feed["imported"]):
        if topic.startswith("/radar/") and topic.endswith("/plots"):
            m = store.deserialize_cdr(raw, mt)
            raw_plots.setdefault(m.radar_id, []).append(m)
    data = b"".join(received)
    buf = B.padded(data)
    blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
    r = cat048.decode(buf, blocks.select(blocks.category == 48))
    sites = yaml.safe_load(feed["sites"].read_text())["sites"]
    total = 0
    for s in sites:
        rows = np.flatnonzero((r.sac == s["sac"]) & (r.sic == s["sic"]))
        msgs = corrected[s["radar_id"]]
        t = np.concatenate([m.time_s for m in msgs])
        rng = np.concatenate([m.range_m for m in msgs])
        az = np.concatenate([m.azimuth_rad for m in msgs])
        h = np.concatenate([m.altitude_m for m in msgs])
        addr = np.concatenate([m.target_address for m in msgs])
        assert len(rows) == len(t), s["radar_id"]
        np.testing.assert_array_equal(r.rho_raw[rows], np.round(rng / 1852 * 256).astype(int))
        np.testing.assert_array_equal(r.theta_raw[rows], np.round(az / (2 * np.pi) * 65536).astype(int) % 65536)
        np.testing.assert_array_equal(r.tod_raw[rows], np.round(np.mod(t, 86400) * 128).astype(int))
        # the items the corrector does not change, as received
        np.testing.assert_array_equal(np.maximum(r.address[rows], 0), addr)
        fl = r.fl_raw[rows]
        has = fl > -(1 << 20)
        np.testing.assert_allclose(fl[has] * 0.25 * 30.48, h[has])
        assert np.all(np.isnan(h[~has]))
        total += len(rows)
        # and they are corrected: most records as sent back differ from the records as sent
        # (the corrector applies the saved estimate once its gates admit it, later the
        # estimator's own)
        if offline[s["radar_id"]]["valid"]:
            sent_rho = np.round(np.concatenate([m.range_m for m in raw_plots[s["radar_id"]]]) / 1852 * 256)
            assert np.mean(r.rho_raw[rows] != sent_rho) > 0.25, s["radar_id"]
    assert total == feed["n_plots"]
