"""compose.yaml is what `proctor up` runs: its services resolve to proctor commands we implement."""
import shutil
import subprocess
from pathlib import Path

import pytest

from services.run import SERVICE_COMMANDS
from services.up import UpConfig, interpolate, load_services

ROOT = Path(__file__).resolve().parents[2]


def test_interpolation_follows_compose_rules():
    assert interpolate("${A:-x}/y", {}) == "x/y"
    assert interpolate("${A:-x}/y", {"A": "z"}) == "z/y"
    assert interpolate("${A}", {}) == ""


def test_up_resolves_compose_services_with_replicated_actors():
    cfg = UpConfig(compose=str(ROOT / "compose.yaml"), actors=3, task="gauze_retrieve", steps=123)
    services = load_services(cfg, {"PROCTOR_TASK": "gauze_retrieve", "PROCTOR_STEPS": "123", "PROCTOR_RUN_DIR": "/r"})
    assert sorted(services) == ["actor-0", "actor-1", "actor-2", "evaluator", "learner", "station", "supervisor"]
    learner = services["learner"]["command"]
    assert learner[:2] == ["proctor", "learner"] and "gauze_retrieve" in learner and "123" in learner
    assert learner[learner.index("--run-dir") + 1] == "/r/learner"
    assert services["actor-2"]["command"][services["actor-2"]["command"].index("--actor-id") + 1] == "actor-2"
    for svc in services.values():
        assert svc["command"][1] in SERVICE_COMMANDS


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose (Debian's package) not installed")
def test_docker_compose_validates_the_file():
    out = subprocess.run(["docker-compose", "-f", str(ROOT / "compose.yaml"), "config"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "eclipse/zenoh" in out.stdout


def test_compose_services_authenticate_as_their_role():
    cfg = UpConfig(compose=str(ROOT / "compose.yaml"), actors=1)
    services = load_services(cfg, {})
    for name, user in (("learner", "learner"), ("actor-0", "actor"), ("supervisor", "supervisor"),
                       ("evaluator", "evaluator"), ("station", "station")):
        assert services[name]["environment"]["PROCTOR_ZENOH_USER"] == user
        assert services[name]["environment"]["PROCTOR_ZENOH_PASSWORD_FILE"] == "/run/secrets/zenoh_password"


def test_actors_get_the_control_period_and_frames_from_the_variables():
    def actor_flags(env):
        command = load_services(UpConfig(compose=str(ROOT / "compose.yaml"), actors=2), env)["actor-1"]["command"]
        return command[command.index("--control-period") + 1], command[command.index("--frames") + 1]

    assert actor_flags({}) == ("0.05", "on")  # the camera is on for whoever looks; real time for a person
    assert actor_flags({"PROCTOR_CONTROL_PERIOD": "0", "PROCTOR_FRAMES": "off"}) == ("0", "off")


def test_up_flags_reach_the_actor_commands(tmp_path):
    import argparse

    from services import up

    parser = argparse.ArgumentParser()
    up.add_arguments(parser)
    cfg = up.config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml")]))
    assert (cfg.control_period, cfg.frames) == (0.05, True)
    cfg = up.config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml"), "--control-period", "0.1",
                                                 "--frames", "off"]))
    command = load_services(cfg, up.compose_variables(cfg, tmp_path))["actor-0"]["command"]
    assert command[command.index("--control-period") + 1] == "0.1" and command[command.index("--frames") + 1] == "off"
    with pytest.raises(SystemExit, match="control-period"):
        up.config_from_args(parser.parse_args(["--control-period", "-1"]))
