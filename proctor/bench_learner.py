"""Gradient steps per second of our SAC / GAIL-SAC update against stable-baselines3 SAC.

All three run in one process on filled buffers of the same sizes (obs_dim, act_dim, hidden 256x256,
batch 256, auto-tuned α) with the same torch thread count. CPU speed on shared machines drifts by
2x over seconds, so the timings are interleaved in `rounds` rounds (ours-SAC, ours-GAIL, SB3, ...)
and each rate is the median over rounds; ratios are taken per round, then the median.

Each round runs every learner twice: with denormal flushing on ("ftz", what `LearnerConfig`
sets by default) and off ("ieee", torch's default). The setting is per process, so SB3 gets the
same one as ours in each block; SB3 users who do not set it see the "ieee" figure.

    .venv/bin/python -m proctor.bench_learner --steps 25 --rounds 20 --threads 1

Each block is timed twice: wall clock (`steps_per_s`, `ratio_vs_sb3`) and the process's CPU time
(`cpu_steps_per_s`, `ratio_vs_sb3_cpu`), which on a machine shared with other jobs counts only the
time this process ran. `--device cuda` runs all of them on a GPU (the CPU time then means little);
the JSON's config says which device the run used.

SB3 is optional: without `stable_baselines3` importable the result has "sb3": null and a reason.

Our learners run in both backends (`LearnerConfig.backend`): `ours_sac` / `ours_gail_sac` are the
default hand-written backward ("fused"), `ours_*_autograd` the methods' autograd updates
(common/methods/), and with `--compile` also `ours_*_compiled`, the autograd update with its
objectives under torch.compile (`compile_s`: the seconds the first update took, compilation
included, apart from the rates). `ratio_vs_fused` is each one's rate over the fused one's of the same
method, per round, then the median.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from common.learner import Learner, LearnerConfig

BUFFER_FILL = 10_000


def _random_transitions(n: int, obs_dim: int, act_dim: int, human_fraction: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "terminated": rng.random(n) < 0.01,
        "truncated": np.zeros(n, bool),
        "human": rng.random(n) < human_fraction,
        "policy_version": np.zeros(n, np.int64),
    }


def _our_learner(method: str, obs_dim: int, act_dim: int, threads: int, device: str = "cpu",
                 backend: str = "fused", compiled: bool = False) -> Learner:
    cfg = LearnerConfig(method=method, learning_starts=0, buffer_capacity=BUFFER_FILL, torch_threads=threads,
                        flush_denormal=False, device=device, backend=backend)  # the bench sets flush per block, for SB3 too
    learner = Learner(obs_dim, act_dim, cfg)
    if compiled:
        learner._gradient_step.__self__.compile()  # the autograd update's objectives (common/methods/)
    learner.ingest(_random_transitions(BUFFER_FILL, obs_dim, act_dim, 0.0 if method == "sac" else 0.2, 0))
    return learner


def _sb3_model(obs_dim: int, act_dim: int, device: str = "cpu"):
    """An SB3 SAC with the same sizes and a replay buffer filled with random transitions."""
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    class _Box(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(obs_dim, np.float32), {}

        def step(self, action):
            return np.zeros(obs_dim, np.float32), 0.0, False, False, {}

    model = SAC("MlpPolicy", _Box(), batch_size=256, buffer_size=BUFFER_FILL, learning_starts=0,
                policy_kwargs={"net_arch": [256, 256]}, device=device, seed=0)
    model.set_logger(configure(None, []))
    data = _random_transitions(BUFFER_FILL, obs_dim, act_dim, 0.0, 0)
    rb = model.replay_buffer
    rb.observations[:] = data["obs"][:, None]
    rb.next_observations[:] = data["next_obs"][:, None]
    rb.actions[:] = data["action"][:, None]
    rb.rewards[:] = data["reward"][:, None]
    rb.dones[:] = data["terminated"][:, None]
    rb.full, rb.pos = True, 0
    return model


def _quartiles(values: list[float]) -> list[float]:
    """[25th, 75th] percentile (how much the per-round ratios spread)."""
    if len(values) < 2:
        return [values[0], values[0]]
    q = statistics.quantiles(values, n=4)
    return [q[0], q[2]]


def _rates(fn, steps: int, device: str) -> tuple[float, float]:
    """(steps per wall-clock second, steps per second of this process's CPU time) of fn(steps)."""
    sync = torch.cuda.synchronize if device != "cpu" else (lambda: None)
    sync()
    t0, c0 = time.perf_counter(), time.process_time()
    fn(steps)
    sync()
    return steps / (time.perf_counter() - t0), steps / max(time.process_time() - c0, 1e-9)


def _ratios(per_round: dict) -> dict:
    """Per-round ratios of ours to SB3, for each flush mode and learner."""
    return {m: {k: [a / b for a, b in zip(r[k], r["sb3_sac"])] for k in r if k.startswith("ours_")}
            for m, r in per_round.items()}


def _ratios_vs_fused(per_round: dict) -> dict:
    """Per-round ratios of each other backend to the fused one of the same method."""
    fused = lambda k: "ours_gail_sac" if k.startswith("ours_gail_sac") else "ours_sac"
    return {m: {k: [a / b for a, b in zip(r[k], r[fused(k)])] for k in r
                if k.startswith("ours_") and k not in ("ours_sac", "ours_gail_sac")}
            for m, r in per_round.items()}


def bench_learner(steps: int = 25, threads: int = 1, obs_dim: int = 10, act_dim: int = 3,
                  include_sb3: bool = True, rounds: int = 20, warmup: int = 20, device: str = "cpu",
                  compile: bool = False) -> dict:
    """Median gradient steps/s of ours (sac, gail_sac; fused, autograd and, with `compile`, compiled
    autograd) and SB3 SAC, interleaved over `rounds`."""
    torch.set_num_threads(threads)
    backends = {"": ("fused", False), "_autograd": ("autograd", False), **({"_compiled": ("autograd", True)} if compile else {})}
    runners = {f"ours_{method}{suffix}": _our_learner(method, obs_dim, act_dim, threads, device, backend, compiled).update
               for suffix, (backend, compiled) in backends.items() for method in ("sac", "gail_sac")}
    compile_s = {}
    for k in (k for k in runners if k.endswith("_compiled")):  # compiles on its first update
        torch.set_flush_denormal(True)
        t0 = time.perf_counter()
        runners[k](1)
        compile_s[k] = time.perf_counter() - t0
    sb3_reason = None
    if include_sb3:
        try:
            model = _sb3_model(obs_dim, act_dim, device)
            runners["sb3_sac"] = lambda n: model.train(gradient_steps=n, batch_size=256)
        except ImportError as exc:
            sb3_reason = f"stable-baselines3 not importable: {exc}"
    else:
        sb3_reason = "include_sb3=False"
    torch.set_num_threads(threads)  # in case constructing SB3 changed it
    modes = {"ftz": True, "ieee": False}
    for flush in modes.values():
        torch.set_flush_denormal(flush)
        for fn in runners.values():
            fn(warmup)
    per_round = {m: {k: [] for k in runners} for m in modes}
    per_round_cpu = {m: {k: [] for k in runners} for m in modes}
    for _ in range(rounds):
        for mode, flush in modes.items():
            torch.set_flush_denormal(flush)
            for k, fn in runners.items():
                wall, cpu = _rates(fn, steps, device)
                per_round[mode][k].append(wall)
                per_round_cpu[mode][k].append(cpu)
    torch.set_flush_denormal(False)

    medians = lambda rounds_: {m: {k: statistics.median(v) for k, v in r.items()} for m, r in rounds_.items()}
    result = {
        "config": {"steps": steps, "rounds": rounds, "threads": threads, "obs_dim": obs_dim,
                   "act_dim": act_dim, "hidden": [256, 256], "batch_size": 256, "device": device,
                   "compile": compile, "torch": torch.__version__},
        "steps_per_s": medians(per_round),
        "cpu_steps_per_s": medians(per_round_cpu),
        "per_round": per_round,
        "per_round_cpu": per_round_cpu,
        "sb3": None,
        "ratio_vs_fused": medians(_ratios_vs_fused(per_round)),
        "ratio_vs_fused_cpu": medians(_ratios_vs_fused(per_round_cpu)),
        "compile_s": compile_s,
    }
    if "sb3_sac" in runners:
        import stable_baselines3

        result["sb3"] = {"version": stable_baselines3.__version__}
        ratios, ratios_cpu = _ratios(per_round), _ratios(per_round_cpu)
        result["ratio_vs_sb3"] = medians(ratios)
        result["ratio_vs_sb3_quartiles"] = {m: {k: _quartiles(v) for k, v in r.items()} for m, r in ratios.items()}
        result["ratio_vs_sb3_cpu"] = medians(ratios_cpu)
        result["ratio_vs_sb3_cpu_quartiles"] = {m: {k: _quartiles(v) for k, v in r.items()}
                                                for m, r in ratios_cpu.items()}
    else:
        result["sb3_reason"] = sb3_reason
    return result


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=25, help="gradient steps per timed block")
    p.add_argument("--rounds", type=int, default=20, help="interleaved rounds (median reported)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads for all three")
    p.add_argument("--obs-dim", type=int, default=10)
    p.add_argument("--act-dim", type=int, default=3)
    p.add_argument("--no-sb3", action="store_true", help="skip the stable-baselines3 measurement")
    p.add_argument("--device", default="cpu", help="torch device of all of them: cpu or cuda (LearnerConfig.device)")
    p.add_argument("--compile", action="store_true", help="also the autograd update under torch.compile")
    args = p.parse_args(argv)
    print(json.dumps(bench_learner(args.steps, args.threads, args.obs_dim, args.act_dim,
                                   not args.no_sb3, args.rounds, device=args.device, compile=args.compile), indent=2))


if __name__ == "__main__":
    main()
