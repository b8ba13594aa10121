"""`proctor chaos --hosts 3 --partition S` for real: three hosts as network namespaces (proctor/mesh.py),
one Zenoh router each linked through a relay delaying 20 ms each way with 1 % loss on each link;
actor host 1 is cut off by an nftables drop rule while a station on the central host drives one of
its actors, then healed. Nothing may be lost, duplicated or counted twice, the actor must hold by its
own watchdog within its deadline of the cut, and nothing of the cut lease may move it after the heal."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from proctor.mesh import requirements_missing

ROOT = Path(__file__).resolve().parents[2]


def require_mesh():
    missing = requirements_missing()
    if missing:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the partition test: {missing}")
        pytest.skip(missing)


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_a_partitioned_actor_host_holds_loses_nothing_and_resumes(tmp_path):
    require_mesh()
    out = subprocess.run(
        [sys.executable, "-m", "proctor.cli", "chaos", "--hosts", "3", "--partition", "15", "--actors", "4",
         "--steps", "2400", "--no-baseline", "--no-mesh-bench", "--seed", "3", "--run-dir", str(tmp_path), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=1150)
    assert out.stdout.strip(), out.stderr[-3000:]
    report = json.loads(out.stdout.strip().splitlines()[-1])
    log = (tmp_path / "chaos.log").read_text()[-3000:] if (tmp_path / "chaos.log").exists() else ""
    # the cut happened, on a real link, and was healed
    assert [p["done"] for p in report["partitions"]] == [True], report["partitions"]
    assert report["placement"]["actor-0"].endswith("-1") and report["placement"]["learner"].endswith("-0")
    station = report["station"]
    assert station["phase"] == "done", station
    assert station["states_during_cut"] == 0, station  # the actor's states stopped while cut off
    # the run: nothing lost, nothing twice, the budget exact, exit 0
    assert report["exit_code"] == 0, log
    assert report["transitions_produced"] >= 2400
    assert (report["lost"], report["duplicates"], report["human_lost"]) == (0, 0, 0), report
    # the supervisor counted every intervention step the actors took, the station's too (none
    # twice across the cut), and the oracle stayed within the budget
    assert report["budget_exact"] and report["budget_used"] == report["human_produced"], report
    assert report["oracle_steps"] <= report["budget"] and report["station_steps"] >= station["steps_before_cut"]
    assert report["human_produced"] >= station["steps_before_cut"] > 0
    # the actor behind the cut held by its own watchdog, within its deadline of the cut ...
    assert station["driving_at_cut"] and station["hold_by"] == "watchdog", station
    assert 0 <= station["hold_after_cut_ms"] <= station["deadline_ms"] + 100.0, station
    assert station["accepted_sent_after_cut"] == 0, station
    # ... and nothing of the cut lease moved it after the heal: not the commands sent into the cut,
    # not the pre-cut ones sent again, not a fresh command of that lease
    assert station["cmds_during_cut"] > 0 and station["stale_cmds_sent_after_heal"] > 0
    assert station["states_after_heal"] > 0 and station["mode_after_heal"] == "hold"
    assert (station["moves_after_heal"], station["cmd_seq_advances_after_heal"]) == (0, 0), station
    # a fresh lease drives it again
    assert station["fresh_epoch"] > station["epoch"] and station["fresh_lease_steps"] > 0, station
    assert out.returncode == 0


LISTENER = r'''
import sys, time
from common.transport import TransportConfig, open_session
tc = TransportConfig(router="tls/localhost:7447", user="learner", password=open(sys.argv[2]).read().strip(),
                     tls_root_ca=sys.argv[3])
with open_session(tc) as s:
    s.declare_subscriber("proctor/actor/*/transitions", lambda sample: print(time.time(), flush=True))
    time.sleep(float(sys.argv[1]))
'''

PUBLISHER = r'''
import sys, time
from common.transport import TransportConfig, open_session
tc = TransportConfig(router="tcp/127.0.0.1:7447", user="actor", password=open(sys.argv[2]).read().strip())
with open_session(tc) as s:
    end = time.time() + float(sys.argv[1])
    while time.time() < end:
        s.put("proctor/actor/actor-9/transitions", repr(time.time()).encode())
        time.sleep(0.05)
'''


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_secured_uplink_of_a_cut_host_comes_back_by_itself_after_the_heal(tmp_path):
    """docs/deploy.md's host router (TLS through the delaying relay, logged in as actor, 1 % loss):
    an actor's puts stop crossing while the link is cut and cross again soon after the heal, with
    no process restarted."""
    require_mesh()
    import time

    from common.security import write_deployment_secrets
    from proctor.mesh import (RELAY_PORT, Mesh, central_endpoint, host_router_config, local_endpoint, python_module,
                              uplink_endpoint)

    cut_s = 15.0
    mesh = Mesh(f"pt{os.getpid() % 100000}", 2)
    procs = []
    with mesh:
        host = mesh.hosts[1]
        files = write_deployment_secrets(tmp_path / "secrets", listen=local_endpoint(True, True),
                                         tls_hosts=("localhost", "127.0.0.1", host.central_address))
        central_conf = tmp_path / "secrets" / "router-secure.json5"
        host_conf = tmp_path / "host-router.json5"
        host_conf.write_text(json.dumps(host_router_config(json.loads(central_conf.read_text()), uplink_endpoint(host, True),
                                                           Path(files["actor"]).read_text().strip(), files["tls_ca"])))
        starts = [(0, python_module("services.run", "router", "--listen", central_endpoint(True), "--config", str(central_conf))),
                  (0, python_module("proctor.mesh", "relay", "--listen", f"{host.central_address}:{RELAY_PORT}",
                                    "--to", "127.0.0.1:7447", "--delay", "0.02")),
                  (1, python_module("services.run", "router", "--listen", local_endpoint(True, False), "--config", str(host_conf)))]
        try:
            for index, argv in starts:
                procs.append(subprocess.Popen(mesh.exec_argv(index, argv), cwd=ROOT, stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
            # the learner's side: this test process is in no namespace, so a session runs in the
            # central host's through a small script that prints each arrival's time
            listener = subprocess.Popen(mesh.exec_argv(0, [sys.executable, "-c", LISTENER, str(cut_s + 60), files["learner"],
                                                           files["tls_ca"]]), cwd=ROOT, stdout=subprocess.PIPE, text=True)
            publisher = subprocess.Popen(mesh.exec_argv(1, [sys.executable, "-c", PUBLISHER, str(cut_s + 45), files["actor"]]),
                                         cwd=ROOT)
            first = listener.stdout.readline()  # the first put across: the chain is up
            assert first.strip(), "nothing crossed the link before the cut"
            time.sleep(2.0)
            mesh.cut(1)
            t_cut = time.time()
            time.sleep(cut_s)
            mesh.heal(1)
            t_heal = time.time()
            publisher.wait(120)
            arrivals = [float(x) for x in listener.communicate(timeout=120)[0].split()]
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.wait(10)
    during = [t for t in arrivals if t_cut + 0.5 < t < t_heal]
    after = [t for t in arrivals if t > t_heal]
    print(f"uplink back {after[0] - t_heal:.2f} s after the heal" if after else "uplink never came back")
    assert during == [] and after, (len(during), len(after))
    assert after[0] - t_heal < 10.0
