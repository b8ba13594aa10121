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
         "--steps", "1200", "--no-baseline", "--no-mesh-bench", "--seed", "3", "--run-dir", str(tmp_path), "--json"],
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
    assert report["transitions_produced"] >= 1200
    assert (report["lost"], report["duplicates"], report["human_lost"]) == (0, 0, 0), report
    assert report["budget_exact"] and report["human_steps"] <= report["budget"], report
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
