"""`proctor chaos`: a short round of kills, a freeze and a router restart against a real `proctor up`."""
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from proctor.chaos import ChaosConfig, plan_faults, station_held, up_command

ROOT = Path(__file__).resolve().parents[2]


def test_the_fault_schedule_is_seeded_and_spread_over_the_run():
    cfg = ChaosConfig(kills=6, freezes=2, router_restarts=1, steps=6000)
    a, b = plan_faults(cfg, random.Random(3)), plan_faults(cfg, random.Random(3))
    assert [(f.at_step, f.kind) for f in a] == [(f.at_step, f.kind) for f in b]
    assert sorted(f.kind for f in a) == ["freeze"] * 2 + ["kill"] * 6 + ["router"]
    steps = [f.at_step for f in a]
    # placed by progress, so a fast machine cannot finish the run before the schedule
    assert steps == sorted(steps) and steps[0] >= 300 and steps[-1] <= 0.6 * 6000
    assert all(f.not_before >= 8.0 for f in a)


def test_a_mesh_run_cuts_one_actor_host_and_kills_nothing_unless_asked():
    one = plan_faults(ChaosConfig(steps=6000), random.Random(1))
    assert sorted(f.kind for f in one).count("kill") == 20  # one host: the defaults
    mesh = plan_faults(ChaosConfig(steps=6000, hosts=3, partition=30), random.Random(1))
    assert [(f.kind, f.target, f.duration, f.at_step) for f in mesh] == [("partition", "host-1", 30, 900)]
    both = plan_faults(ChaosConfig(steps=6000, hosts=3, partition=30, kills=2), random.Random(1))
    assert sorted(f.kind for f in both) == ["kill", "kill", "partition"]
    argv = up_command(ChaosConfig(hosts=3, deadline=0.25), Path("/tmp/x"), mesh_tag="pc1")
    assert argv[1:4] == ["-m", "proctor.mesh", "up"] and "--actor-arg=--deadline" in argv and "--actor-arg=0.25" in argv


def test_the_partition_station_verdict():
    good = {"phase": "done", "hold_by": "watchdog", "hold_after_cut_ms": 80.0, "deadline_ms": 100.0,
            "moves_after_heal": 0, "cmd_seq_advances_after_heal": 0, "fresh_lease_steps": 10}
    assert station_held(good)
    assert not station_held({**good, "hold_after_cut_ms": -50.0})  # held before the cut: not the cut's hold
    assert not station_held({**good, "hold_after_cut_ms": 400.0})  # held late
    assert not station_held({**good, "hold_by": "let_go"})
    assert not station_held({**good, "moves_after_heal": 1})
    assert not station_held({**good, "cmd_seq_advances_after_heal": 2})
    assert not station_held({**good, "fresh_lease_steps": 0})
    assert not station_held({**good, "phase": "healed"})


@pytest.mark.slow  # chaos: kills and freezes during a run (~1 min)
@pytest.mark.timeout(900)
def test_a_short_chaos_round_loses_nothing(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "proctor.cli", "chaos", "--steps", "1200", "--kills", "3", "--freezes", "1",
         "--router-restarts", "1", "--no-baseline", "--seed", "2", "--insecure",
         "--run-dir", str(tmp_path), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=880)
    assert out.stdout.strip(), out.stderr[-3000:]
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["kills"] >= 3 and report["router_restarts"] == 1 and report["freezes"] == 1, report
    assert report["exit_code"] == 0, (tmp_path / "chaos.log").read_text()[-3000:]
    assert report["transitions_produced"] >= 1200
    assert (report["lost"], report["duplicates"], report["human_lost"]) == (0, 0, 0), report
    assert report["human_produced"] > 0 and report["human_steps"] <= report["budget"]
    restarts = json.loads((tmp_path / "chaos" / "restarts.json").read_text())["restarts"]
    assert sum(restarts.values()) >= 4  # every kill and the router's restart were restarts of proctor up
    assert out.returncode == 0


def test_a_mesh_says_what_it_needs_before_it_starts(monkeypatch):
    import proctor.mesh as mesh

    monkeypatch.setattr(mesh.os, "geteuid", lambda: 1000)
    assert "root" in mesh.requirements_missing()
    monkeypatch.setattr(mesh.os, "geteuid", lambda: 0)
    monkeypatch.setattr(mesh.shutil, "which", lambda tool: None if tool == "nft" else f"/usr/sbin/{tool}")
    assert mesh.requirements_missing() == "needs `nft` (Debian package nftables)"
    with pytest.raises(SystemExit, match="nftables"):
        from proctor.cli import main

        main(["chaos", "--hosts", "3", "--partition", "30", "--json"])
