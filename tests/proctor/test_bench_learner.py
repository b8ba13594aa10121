"""`proctor bench learner`: the JSON names the device it ran on; --device reaches every learner."""
import json
import subprocess
import sys

import pytest
import torch

from proctor.bench_learner import bench_learner

TINY = ["--steps", "2", "--rounds", "1"]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "proctor.cli", "bench", "learner", "--json", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_json_reports_the_device():
    done = run_cli(*TINY, "--no-sb3", "--device", "cpu")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["bench"] == "learner" and result["config"]["device"] == "cpu"
    for rates in ("steps_per_s", "cpu_steps_per_s"):
        for mode in ("ftz", "ieee"):
            assert result[rates][mode]["ours_sac"] > 0 and result[rates][mode]["ours_gail_sac"] > 0
            assert result[rates][mode]["ours_sac_autograd"] > 0 and result[rates][mode]["ours_gail_sac_autograd"] > 0
    assert set(result["ratio_vs_fused"]["ftz"]) == {"ours_sac_autograd", "ours_gail_sac_autograd"}
    assert result["compile_s"] == {} and result["config"]["compile"] is False
    assert result["sb3"] is None and result["sb3_reason"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cli_cuda_without_cuda_fails_naming_the_device():
    done = run_cli(*TINY, "--no-sb3", "--device", "cuda")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "device is 'cuda'" in done.stderr and "torch.cuda.is_available() is False" in done.stderr


def test_ratios_against_sb3_per_round():
    pytest.importorskip("stable_baselines3")
    result = bench_learner(steps=2, rounds=2, warmup=1, device="cpu")
    assert result["config"]["device"] == "cpu" and result["sb3"]["version"]
    for key in ("ratio_vs_sb3", "ratio_vs_sb3_cpu"):
        per_round = result["per_round" if key == "ratio_vs_sb3" else "per_round_cpu"]["ftz"]
        ratios = sorted(a / b for a, b in zip(per_round["ours_gail_sac"], per_round["sb3_sac"]))
        assert result[key]["ftz"]["ours_gail_sac"] == pytest.approx(sum(ratios) / 2)  # median of two rounds
