"""compose.yaml is what `proctor up` runs: its services resolve to proctor commands we implement."""
import shutil
import subprocess
from pathlib import Path

import pytest

from services.run import SERVICE_COMMANDS
from common.tasks import GAIL_FORMS
from services.up import UpConfig, compose_variables, interpolate, load_services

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
    assert learner[:2] == ["proctor", "learner"]
    assert services["learner"]["environment"]["PROCTOR_TASK"] == "gauze_retrieve"
    assert services["learner"]["environment"]["PROCTOR_STEPS"] == "123"
    assert learner[learner.index("--run-dir") + 1] == "/r/learner"
    assert services["actor-2"]["command"][services["actor-2"]["command"].index("--actor-id") + 1] == "actor-2"
    for svc in services.values():
        assert svc["command"][1] in SERVICE_COMMANDS


def parsed_service(name: str, services: dict, monkeypatch):
    """The config a compose service would run with: its command parsed by its own main with its environment."""
    import argparse
    import importlib
    import os

    svc = services[name]
    for key in [k for k in os.environ if k.startswith("PROCTOR_")]:
        monkeypatch.delenv(key)
    for key, value in svc["environment"].items():
        if not key.startswith("PROCTOR_ZENOH_"):  # the container's credentials (checked above)
            monkeypatch.setenv(key, value)
    module = importlib.import_module(SERVICE_COMMANDS[svc["command"][1]][0])
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    out = module.config_from_args(parser.parse_args(svc["command"][2:]))
    return out[0] if isinstance(out, tuple) else out


def test_compose_defaults_are_the_codes(monkeypatch):
    """With no variables set, every service runs the task spec's protocol: compose spells no default of its own."""
    from common.learner import LearnerConfig
    from common.tasks import task_spec

    services = load_services(UpConfig(compose=str(ROOT / "compose.yaml"), actors=1), {})
    spec = task_spec("active_track")
    learner = parsed_service("learner", services, monkeypatch)
    assert (learner.task, learner.method, learner.steps, learner.seed) == ("active_track", "gail_sac", spec.steps, 0)
    assert learner.learner_config().gail_form == LearnerConfig().gail_form  # the learner core's default form
    supervisor = parsed_service("supervisor", services, monkeypatch)
    assert (supervisor.budget, supervisor.total_steps, supervisor.demo_steps) == (spec.budget, spec.steps, spec.demo_steps)
    assert parsed_service("evaluator", services, monkeypatch).until_env_steps == spec.steps
    actor = parsed_service("actor-0", services, monkeypatch)
    assert (actor.task, actor.control_period, actor.publish_frames, actor.flow_control) == ("active_track", 0.05, True, True)


def test_compose_variables_reach_every_service(monkeypatch):
    from common.tasks import task_spec

    env = {"PROCTOR_TASK": "gauze_retrieve", "PROCTOR_METHOD": "hi_sac", "PROCTOR_STEPS": "1234", "PROCTOR_SEED": "7",
           "PROCTOR_CONTROL_PERIOD": "0", "PROCTOR_FRAMES": "off", "PROCTOR_RUN_DIR": "/r"}
    services = load_services(UpConfig(compose=str(ROOT / "compose.yaml"), actors=2), env)
    learner = parsed_service("learner", services, monkeypatch)
    assert (learner.task, learner.method, learner.steps, learner.seed) == ("gauze_retrieve", "hi_sac", 1234, 7)
    supervisor = parsed_service("supervisor", services, monkeypatch)
    spec = task_spec("gauze_retrieve")  # the task's budget and demonstration, not ActiveTrack's
    assert (supervisor.budget, supervisor.total_steps, supervisor.demo_steps) == (spec.budget, 1234, spec.demo_steps)
    evaluator = parsed_service("evaluator", services, monkeypatch)
    assert (evaluator.task, evaluator.until_env_steps) == ("gauze_retrieve", 1234)
    actor = parsed_service("actor-1", services, monkeypatch)
    assert (actor.actor_id, actor.task, actor.seed, actor.control_period, actor.publish_frames) == \
        ("actor-1", "gauze_retrieve", 7, 0.0, False)
    services = load_services(UpConfig(compose=str(ROOT / "compose.yaml"), actors=1), {**env, "PROCTOR_METHOD": "sac"})
    assert parsed_service("supervisor", services, monkeypatch).budget == 0
    for form in GAIL_FORMS:  # which GAIL-SAC reaches the learner, from a variable or from `proctor up --gail-form`
        services = load_services(UpConfig(compose=str(ROOT / "compose.yaml"), actors=1),
                                 {**env, "PROCTOR_METHOD": "gail_sac", "PROCTOR_GAIL_FORM": form})
        assert parsed_service("learner", services, monkeypatch).learner_config().gail_form == form
        cfg = UpConfig(compose=str(ROOT / "compose.yaml"), actors=1, gail_form=form)
        assert compose_variables(cfg, ROOT)["PROCTOR_GAIL_FORM"] == form



def test_learner_fields_set_on_proctor_up_reach_its_learner(monkeypatch):
    """`proctor up --set KEY=VALUE` reaches the compose learner's LearnerConfig (as PROCTOR_LEARNER_SET),
    as `proctor train --set` reaches the serial one; a field that is no LearnerConfig's is refused."""
    import argparse

    from services.up import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    cfg = config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml"), "--actors", "1", "--method", "ia_sac",
                                              "--set", "q_target_max=100", "--set", "hidden=[64,64]"]))
    services = load_services(cfg, compose_variables(cfg, Path("/r")))
    learner = parsed_service("learner", services, monkeypatch).learner_config()
    assert (learner.q_target_max, tuple(learner.hidden)) == (100, (64, 64))
    for bad in (["--set", "q_target_maxx=100"], ["--set", "omega= 2"]):
        with pytest.raises(SystemExit):
            config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml"), *bad]))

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


def test_up_flags_reach_the_actor_commands(tmp_path):
    import argparse

    from services import up

    parser = argparse.ArgumentParser()
    up.add_arguments(parser)
    cfg = up.config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml")]))
    assert (cfg.control_period, cfg.frames) == (0.05, True)
    cfg = up.config_from_args(parser.parse_args(["--compose", str(ROOT / "compose.yaml"), "--control-period", "0.1",
                                                 "--frames", "off"]))
    environment = load_services(cfg, up.compose_variables(cfg, tmp_path))["actor-0"]["environment"]
    assert (environment["PROCTOR_CONTROL_PERIOD"], environment["PROCTOR_FRAMES"]) == ("0.1", "off")
    with pytest.raises(SystemExit, match="control-period"):
        up.config_from_args(parser.parse_args(["--control-period", "-1"]))
