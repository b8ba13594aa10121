"""Progress of `proctor train` and `proctor experiment`: a tqdm bar on a terminal (a real pty), plain
lines when the output is a pipe; the Progress class's plain lines, rate and ETA."""
import io
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import fcntl
from pathlib import Path

import pytest

from proctor.progress import Progress, format_eta

ROOT = Path(__file__).resolve().parents[2]
PLAIN = re.compile(r"^\[(train|experiment)\] (\d+)/(\d+) env steps \((\d+)%\).*, [\d.]+ env steps/s, ETA (\d+:\d\d:\d\d|\?)$")


def run_in_pty(argv: list[str], timeout: float = 300.0) -> tuple[int, str]:
    """Run `argv` with a pseudo-terminal (120 columns) as stdout and stderr; its exit code and output."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], timeout)
            if not ready:
                proc.kill()
                raise AssertionError(f"no output for {timeout} s: {b''.join(chunks)[-2000:]!r}")
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
    return proc.wait(timeout=60), b"".join(chunks).decode(errors="replace")


def run_in_pipe(argv: list[str], timeout: float = 300.0) -> tuple[int, str]:
    out = subprocess.run(argv, cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    return out.returncode, out.stdout + out.stderr


def test_plain_lines_every_tenth_with_rate_and_eta_then_a_last_line():
    stream = io.StringIO()
    p = Progress(1000, "env steps", "train", stream=stream, terminal=False)
    for done in range(0, 1001, 50):
        p.update_to(done)
    p.note("[train] an evaluation")
    p.close()
    p.close()  # once only
    lines = stream.getvalue().splitlines()
    assert lines[-2] == "[train] an evaluation"
    progress = [PLAIN.match(line) for line in lines if line != "[train] an evaluation"]
    assert all(progress), lines
    assert [int(m.group(2)) for m in progress] == [100, 200, 300, 400, 500, 600, 700, 800, 900, 1000]
    assert progress[-1].group(4) == "100"


def test_eta_and_its_format():
    assert format_eta(3725) == "1:02:05" and format_eta(None) == "?" and format_eta(float("nan")) == "?"
    p = Progress(100, "env steps", "x", stream=io.StringIO(), terminal=False)
    assert p.eta() is None  # nothing done yet
    p.t0 -= 10.0  # as if 10 s had passed
    p.update_to(25)
    assert p.rate() == pytest.approx(2.5, rel=0.05) and p.eta() == pytest.approx(30.0, rel=0.05)


TRAIN = [sys.executable, "-m", "proctor.cli", "train", "--steps", "400", "--eval-every", "200",
         "--eval-episodes", "1", "--eval-episode-steps", "50", "--learning-starts", "100", "--batch-size", "32"]


@pytest.mark.timeout(300)
def test_train_shows_a_bar_on_a_terminal(tmp_path):
    code, out = run_in_pty(TRAIN + ["--run-dir", str(tmp_path / "run")])
    assert code == 0, out[-3000:]
    assert "\r" in out and re.search(r"train: +\d+%\|", out), out[-3000:]  # tqdm redraws one line
    assert re.search(r"400/400 \[", out) and "env steps/s" in out, out[-3000:]
    assert re.search(r"\[train\] step +200/400 return", out)  # the evaluations above the bar
    assert not PLAIN.search(out)


@pytest.mark.slow  # a second `proctor train` run (~20 s); the plain lines themselves: test_plain_lines_every_tenth_with_rate_and_eta_then_a_last_line
@pytest.mark.timeout(300)
def test_train_prints_plain_lines_into_a_pipe(tmp_path):
    code, out = run_in_pipe(TRAIN + ["--run-dir", str(tmp_path / "run")])
    assert code == 0, out[-3000:]
    assert "\r" not in out and "%|" not in out
    lines = [m for m in map(PLAIN.match, out.splitlines()) if m]
    assert [int(m.group(2)) for m in lines] == [40, 80, 120, 160, 200, 240, 280, 320, 360, 400], out
    assert re.search(r"^\[train\] step +400/400 return", out, re.M)


def experiment_argv(tmp_path: Path) -> list[str]:
    """`proctor experiment` (run_experiment, the real code) on a tiny grid of two short cells with
    evaluations, registered in the child process."""
    code = f"""
import proctor.experiments as e
e.PROFILES[("active-track", "tiny")] = e.Profile("active_track", (50,), (0,), 300, 150, 1, methods=("sac", "gail_sac"))
small = dict(task="active_track", steps=300, eval_every=150, eval_episodes=1, eval_episode_steps=50,
             learning_starts=50, learner={{"batch_size": 32, "hidden": (32, 32)}})
e.cells = lambda profile: [dict(small, method="sac", budget=0, seed=0), dict(small, method="gail_sac", budget=50, seed=0)]
r = e.run_experiment("active-track", "tiny", results={str(tmp_path / "results")!r}, runs={str(tmp_path / "runs")!r}, jobs=2)
print("cells finished", r["cells_finished"])
"""
    return [sys.executable, "-c", code]


@pytest.mark.slow  # a two-cell experiment (~75 s)
@pytest.mark.timeout(400)
def test_experiment_bar_on_a_terminal_and_cells_lines_in_their_logs(tmp_path):
    code, out = run_in_pty(experiment_argv(tmp_path))
    assert code == 0, out[-3000:]
    assert "\r" in out and re.search(r"experiment: +\d+%\|", out) and "cells 2/2" in out, out[-3000:]
    assert "600/600" in out and "cells finished 2" in out, out[-3000:]
    assert "[sac-b0-s0] [train]" not in out  # the cells' own lines: in their train.log only
    log = (tmp_path / "runs" / "experiments" / "active-track" / "tiny" / "sac-b0-s0" / "train.log").read_text()
    assert "[sac-b0-s0] [train] step    300/300" in log
    for tb_cell in ("sac-b0-s0", "gail_sac-b50-s0"):  # TensorBoard event files in every cell
        assert list((tmp_path / "runs" / "experiments" / "active-track" / "tiny" / tb_cell).glob("events.out.*"))


@pytest.mark.slow  # a two-cell experiment (~75 s)
@pytest.mark.timeout(400)
def test_experiment_plain_lines_into_a_pipe(tmp_path):
    code, out = run_in_pipe(experiment_argv(tmp_path))
    assert code == 0, out[-3000:]
    assert "\r" not in out and "%|" not in out
    assert "[experiment] sac-b0-s0: done" in out and "[experiment] gail_sac-b50-s0: done" in out
    lines = [m for m in map(PLAIN.match, out.splitlines()) if m]
    assert lines and lines[-1].group(2) == "600" and "cells 2/2" in lines[-1].group(0), out
    assert "[sac-b0-s0] [train] step    300/300" in out  # the cells' lines, plainly
