"""`proctor up` on stdout: its own lines, one line per evaluation and errors (the full output of every
service stays in <run-dir>/logs/; --verbose streams it); and the TensorBoard event files its learner,
evaluator and supervisor write in their run directories. Real processes, a real embedded router."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from common.transport import free_tcp_endpoint
from services.evaluator.main import evaluation_line
from services.up import console_line

ROOT = Path(__file__).resolve().parents[2]
ROW = {"policy_version": 7, "env_steps": 800, "return_mean": 12.345, "return_std": 1.5, "camera_losses": 2,
       "success_rate": 0.0, "interventions": 40, "eval_s": 3.25}


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_console_keeps_evaluations_errors_and_ups_lines_and_drops_the_json_streams():
    line = evaluation_line(ROW)
    assert console_line(f"[evaluator] {line}") == line  # the service's prefix is not shown twice
    assert console_line("[up] run directory /x; router tcp/127.0.0.1:1; services: learner") is not None
    assert console_line("[learner] [learner] done: 800 env steps, 700 updates") == "[learner] done: 800 env steps, 700 updates"
    assert console_line("[supervisor] 2026-01-01 10:00:00,000 proctor.supervisor ERROR supervisor loop error") is not None
    assert console_line("[learner] Traceback (most recent call last):") is not None
    for noise in ('[learner] [learner] stats {"env_steps": 800}', '[learner] [learner] config {"learner": {}}',
                  '[supervisor] {"role": "supervisor", "exit": {}}', "[evaluator] [evaluator] stats {}",
                  "[actor-0] 2026-01-01 10:00:00,000 proctor.actor INFO actor-0 up", '[evaluator] {"v": 1}'):
        assert console_line(noise) is None, noise


def small_compose(tmp_path: Path) -> Path:
    """A router and one service (named evaluator) that prints what real services print: a JSON stats line, an
    evaluation line (the evaluator's own format) and an error."""
    script = tmp_path / "evaluator.py"
    script.write_text(textwrap.dedent(f"""
        print('[learner] stats {{"env_steps": 800, "gaps": 0}}', flush=True)
        print({evaluation_line(ROW)!r}, flush=True)
        print("2026-01-01 10:00:00,000 proctor.evaluator ERROR something broke", flush=True)
    """))
    path = tmp_path / "compose.yaml"
    path.write_text("services:\n  zenoh-router:\n    image: eclipse/zenoh:1.10.2\n"
                    f"  evaluator:\n    command: [\"{sys.executable}\", \"{script}\"]\n")
    return path


@pytest.mark.timeout(120)
@pytest.mark.parametrize("verbose", [False, True])
def test_stdout_is_the_summary_unless_verbose_and_the_log_has_everything(tmp_path, verbose):
    compose, run_dir = small_compose(tmp_path), tmp_path / "run"
    argv = [sys.executable, "-m", "services.run", "up", "--compose", str(compose), "--insecure", "--run-dir",
            str(run_dir), "--router", free_tcp_endpoint()] + (["--verbose"] if verbose else [])
    out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stdout + out.stderr
    shown = out.stdout.splitlines()
    assert evaluation_line(ROW) in " ".join(shown) and any("ERROR something broke" in s for s in shown)
    assert any(s.startswith("[up] done: ") for s in shown)
    stats_shown = [s for s in shown if '[learner] stats {"env_steps": 800' in s]
    assert len(stats_shown) == (1 if verbose else 0), shown
    log = (run_dir / "logs" / "evaluator.log").read_text()
    assert '[learner] stats {"env_steps": 800' in log and evaluation_line(ROW) in log


@pytest.mark.slow  # a `proctor up` run to its evaluations (~35 s); test_up.py is the default suite's
@pytest.mark.timeout(600)
def test_up_prints_one_line_per_evaluation_and_writes_event_files(tmp_path):
    run_dir = tmp_path / "run"
    argv = [sys.executable, "-m", "services.run", "up", "--actors", "1", "--steps", "600", "--insecure",
            "--router", free_tcp_endpoint(), "--run-dir", str(run_dir), "--compose", str(ROOT / "compose.yaml")]
    out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=560)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    shown = out.stdout.splitlines()
    rows = [json.loads(line) for line in (run_dir / "evaluator" / "metrics.jsonl").read_text().splitlines()]
    evaluations = [s for s in shown if s.startswith("[evaluator] v")]
    assert rows and len(evaluations) == len(rows), shown
    assert evaluations[-1] == evaluation_line(rows[-1])
    assert not [s for s in shown if " stats {" in s or " config {" in s], shown  # the JSON streams: logs only
    assert "[learner] stats {" in (run_dir / "logs" / "learner.log").read_text()

    ev = read_scalars(run_dir / "evaluator")
    assert [step for step, _ in ev["eval/return_mean"]] == [r["env_steps"] for r in rows]
    assert ev["eval/camera_losses"][-1][1] == rows[-1]["camera_losses"]
    learner = read_scalars(run_dir / "learner")
    for tag in ("learner/loss/critic", "learner/loss/actor", "learner/alpha", "learner/updates"):
        assert learner.get(tag), (tag, sorted(learner))
    steps = [step for step, _ in learner["learner/updates"]]
    ingested = json.loads((run_dir / "learner" / "summary.json").read_text())["env_steps"]
    assert steps == sorted(steps) and steps[-1] <= ingested, (steps, ingested)  # (actors' last batches may pass 600)
    supervisor = read_scalars(run_dir / "supervisor")
    budget = json.loads((run_dir / "supervisor" / "summary.json").read_text())["budget"]
    used = supervisor["interventions/used"]  # the scripted station takes actor-0 over: there are events
    assert used and 0 < used[-1][1] <= budget["used"], (used, budget)
    starts = sum(json.loads(line)["event"] == "start"
                 for line in (run_dir / "supervisor" / "interventions.jsonl").read_text().splitlines())
    assert supervisor["interventions/leases"][-1][1] == starts >= 1
