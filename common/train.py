"""`proctor train`: one process runs actor, learner, simulated human and evaluator wired directly.

Algorithm 1 of the paper: each env step the agent samples an action, the simulated human may
overwrite it (Eq. 8), the transition goes to R_E or R_A by its human flag, and the learner takes
`updates_per_step` gradient steps. Every `eval_every` env steps the deterministic policy is evaluated
on its own copy of the task. The run directory holds the resolved config, metrics JSONL, the
checkpoint and a learning-curve PNG; restarting the same command resumes from the checkpoint.

Checkpoints are taken at episode boundaries (the first boundary after each `checkpoint_every` steps),
with every RNG state, so a resumed run continues exactly as an uninterrupted one would.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.evaluation import EVAL_SEED_BASE, eval_seeds, evaluate_policy  # noqa: F401 (EVAL_SEED_BASE re-exported)

#: Per-task defaults of the paper's protocol (Section V-VI).
TASK_DEFAULTS = {
    "active_track": dict(steps=10_000, budget=500, demo_steps=0, eval_every=100, eval_episodes=5,
                         eval_episode_steps=200, learning_starts=500),
    "gauze_retrieve": dict(steps=40_000, budget=1_000, demo_steps=200, eval_every=1_000, eval_episodes=100,
                           eval_episode_steps=None, learning_starts=1_000),
}


@dataclass
class TrainConfig:
    """One training run (a cell of an experiment: task × method × budget × seed)."""

    task: str = "active_track"
    """active_track or gauze_retrieve"""
    method: str = "gail_sac"
    """sac, hi_sac, ia_sac or gail_sac"""
    steps: int | None = None
    """env steps of the run (default: 10,000 ActiveTrack, 40,000 GauzeRetrieve)"""
    seed: int = 0
    budget: int | None = None
    """human intervention steps (default 500 / 1,000); forced to 0 for sac"""
    demo_steps: int | None = None
    """initial full demonstration steps (default 0 / 200); forced to 0 for sac"""
    eval_every: int | None = None
    eval_episodes: int | None = None
    eval_episode_steps: int | None = None
    """episode length during evaluation (ActiveTrack 200; None keeps the task's own)"""
    updates_per_step: int = 1
    learning_starts: int | None = None
    """uniform random actions and no updates until this many transitions"""
    checkpoint_every: int = 2_000
    operator_noise: float = 0.0
    operator_delay: int = 0
    run_dir: str | None = None
    """default runs/{task}-{method}-b{budget}-s{seed}"""
    learner: dict = field(default_factory=dict)
    """overrides of LearnerConfig fields (batch_size, lr, omega, ...)"""

    def resolved(self) -> "TrainConfig":
        """A copy with every default filled in for the task and method."""
        if self.task not in TASK_DEFAULTS:
            raise ValueError(f"unknown task {self.task!r}; choose from {sorted(TASK_DEFAULTS)}")
        d = TASK_DEFAULTS[self.task]
        cfg = dataclasses.replace(self, learner=dict(self.learner))
        for name in ("steps", "budget", "demo_steps", "eval_every", "eval_episodes", "learning_starts"):
            if getattr(cfg, name) is None:
                setattr(cfg, name, d[name])
        if cfg.eval_episode_steps is None:
            cfg.eval_episode_steps = d["eval_episode_steps"]
        if cfg.method == "sac":
            cfg.budget, cfg.demo_steps = 0, 0
        if cfg.run_dir is None:
            cfg.run_dir = str(Path("runs") / cell_name(cfg))
        if cfg.steps <= 0 or cfg.eval_every <= 0 or cfg.eval_episodes <= 0:
            raise ValueError("steps, eval_every and eval_episodes must be positive")
        return cfg


def cell_name(cfg: TrainConfig) -> str:
    return f"{cfg.task}-{cfg.method}-b{cfg.budget}-s{cfg.seed}"


class Run:
    """The state of one training run and the steps that advance it (see module docstring)."""

    def __init__(self, cfg: TrainConfig):
        from common.envs import make
        from common.interventions import InterventionSchedule, SimulatedHuman, make_trigger
        from common.learner import Learner, LearnerConfig
        from common.operators import OperatorQuality, make_operator

        self.cfg = cfg = cfg.resolved()
        self.dir = Path(cfg.run_dir)
        self.env = make(cfg.task).unwrapped
        self.eval_env = make(cfg.task).unwrapped
        obs_dim = self.env.observation_space.shape[0]
        act_dim = self.env.action_space.shape[0]
        lcfg = LearnerConfig(**{"method": cfg.method, "seed": cfg.seed, "learning_starts": cfg.learning_starts,
                                **cfg.learner})
        self.learner = Learner(obs_dim, act_dim, lcfg)
        self.human = None
        if cfg.budget > 0 or cfg.demo_steps > 0:
            operator = make_operator(cfg.task, OperatorQuality(cfg.operator_noise, cfg.operator_delay), seed=cfg.seed)
            schedule = InterventionSchedule(cfg.budget, cfg.steps, cfg.demo_steps)
            self.human = SimulatedHuman(operator, schedule, make_trigger(cfg.task))
        self.rng = np.random.default_rng(cfg.seed)
        self.t = 0
        self.episode = 0
        self.train_camera_losses = 0
        self.train_successes = 0
        self.train_returns: list[float] = []
        self._episode_return = 0.0
        self.obs = None

    # ---------------------------------------------------------------- episode and step

    def begin_episode(self) -> None:
        self.obs, _ = self.env.reset(seed=self.cfg.seed * 1_000_003 + self.episode)
        self._episode_return = 0.0
        if self.human:
            self.human.begin_episode()

    def agent_action(self) -> np.ndarray:
        if self.t < self.cfg.learning_starts:
            return self.rng.uniform(-1, 1, self.env.action_space.shape).astype(np.float32)
        return self.learner.act(self.obs)

    def env_step(self) -> bool:
        """One env step with the human's overwrite, ingest and updates; True when the episode ended."""
        human_action = self.human.action(self.t, self.obs) if self.human else None
        action = human_action if human_action is not None else self.agent_action()
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        self.learner.ingest({
            "obs": self.obs[None], "action": np.asarray(action, np.float32)[None],
            "reward": np.array([reward], np.float32), "next_obs": next_obs[None],
            "terminated": np.array([terminated]), "truncated": np.array([truncated]),
            "human": np.array([human_action is not None]),
            "policy_version": np.array([self.learner.policy_version], np.int64),
        })
        self.t += 1
        if self.learner.ready:
            self.learner.update(self.cfg.updates_per_step)
        self.obs = next_obs
        self._episode_return += reward
        if terminated or truncated:
            self.train_camera_losses += bool(info.get("camera_lost", False))
            self.train_successes += bool(info.get("is_success", False))
            self.train_returns.append(self._episode_return)
            self.episode += 1
            return True
        return False

    # ---------------------------------------------------------------- evaluation

    def evaluate(self) -> dict:
        """Deterministic policy on the eval copy of the task, the same seeds at every evaluation."""
        result = evaluate_policy(self.eval_env, lambda obs: self.learner.act(obs, deterministic=True),
                                 eval_seeds(self.cfg.eval_episodes), self.cfg.eval_episode_steps)
        m = self.learner.metrics()
        return {
            "env_steps": self.t,
            "learner_steps": self.learner.updates,
            "policy_version": self.learner.policy_version,
            **result,
            "interventions": self.human.used if self.human else 0,
            "demo_steps": self.human.demo_used if self.human else 0,
            "train_episodes": self.episode,
            "train_camera_losses": self.train_camera_losses,
            "train_successes": self.train_successes,
            "human_buffer": m["replay/human"],
            "agent_buffer": m["replay/agent"],
            **{k: v for k, v in m.items() if not k.startswith("replay/") and k not in ("policy_version",)},
        }

    # ---------------------------------------------------------------- checkpoints

    def state_dict(self) -> dict:
        return {
            "format": 1,
            "config": dataclasses.asdict(self.cfg),
            "t": self.t, "episode": self.episode,
            "train_camera_losses": self.train_camera_losses, "train_successes": self.train_successes,
            "train_returns": list(self.train_returns),
            "rng": self.rng.bit_generator.state,
            "learner": self.learner.state_dict(),
            "human": self.human.state_dict() if self.human else None,
            "operator_rng": self.human.operator.rng.bit_generator.state if self.human else None,
        }

    def load_state_dict(self, state: dict) -> None:
        self.t, self.episode = int(state["t"]), int(state["episode"])
        self.train_camera_losses = int(state["train_camera_losses"])
        self.train_successes = int(state["train_successes"])
        self.train_returns = list(state["train_returns"])
        self.rng.bit_generator.state = state["rng"]
        self.learner.load_state_dict(state["learner"])
        if self.human:
            self.human.load_state_dict(state["human"])
            self.human.operator.rng.bit_generator.state = state["operator_rng"]

    def save_checkpoint(self) -> None:
        import torch

        path = self.dir / "checkpoint.pt"
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)

    def try_resume(self) -> bool:
        import torch

        path = self.dir / "checkpoint.pt"
        if not path.exists():
            return False
        state = torch.load(path, map_location="cpu", weights_only=False)
        saved = state["config"]
        ours = dataclasses.asdict(self.cfg)
        differing = {k for k in ours if k != "run_dir" and saved.get(k) != ours[k]}
        if differing:
            raise ValueError(f"{path} belongs to a run with different settings: {sorted(differing)}; "
                             "use another --run-dir or delete the checkpoint")
        self.load_state_dict(state)
        return True


def read_metrics(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a torn last line from a crash: the checkpoint decides what is kept
    return rows


def write_metrics(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)


def run_training(cfg: TrainConfig, log=print, stop_at: int | None = None, deadline: float | None = None) -> dict:
    """Run (or resume) one training run; returns a summary with the metrics rows.

    stop_at: leave early, checkpointed, at the first episode boundary at or after this env step
    (the summary then says `complete: False`); the same call later resumes from there.
    deadline: the same, at the first episode boundary after this `time.time()`.
    """
    run = Run(cfg)
    cfg = run.cfg
    run.dir.mkdir(parents=True, exist_ok=True)
    (run.dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
    metrics_path = run.dir / "metrics.jsonl"
    resumed = run.try_resume()
    # keep only the rows the checkpoint had produced (a crash after them is replayed exactly)
    rows = [r for r in read_metrics(metrics_path) if r["env_steps"] <= run.t] if resumed else []
    write_metrics(metrics_path, rows)
    log(f"[train] {cell_name(cfg)}: {'resumed at step ' + str(run.t) if resumed else 'started'} -> {run.dir}")
    next_checkpoint = (run.t // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    t0, t_start = time.perf_counter(), run.t
    with metrics_path.open("a") as out:
        while run.t < cfg.steps:
            run.begin_episode()
            while run.t < cfg.steps:
                ended = run.env_step()
                if run.t % cfg.eval_every == 0:
                    row = run.evaluate()
                    row["wall_s"] = time.perf_counter() - t0
                    rows.append(row)
                    out.write(json.dumps(row) + "\n")
                    out.flush()
                    log(_progress(row, cfg))
                if ended:
                    break
            stopping = (stop_at is not None and run.t >= stop_at) or (deadline is not None and time.time() > deadline)
            if run.t >= next_checkpoint or run.t >= cfg.steps or stopping:
                run.save_checkpoint()
                next_checkpoint = (run.t // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            if stopping and run.t < cfg.steps:
                log(f"[train] stopping at step {run.t} (checkpointed); run the same command to resume")
                return {"cell": cell_name(cfg), "complete": False, "env_steps": run.t, "rows": rows}
    elapsed = time.perf_counter() - t0
    summary = summarise(rows, cfg)
    summary.update(complete=True, env_steps_per_s=(run.t - t_start) / elapsed if elapsed > 0 else math.nan, run_dir=str(run.dir))
    (run.dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    from common.plots import plot_learning_curve

    plot_learning_curve(rows, run.dir / "learning_curve.png", title=cell_name(cfg))
    return {**summary, "rows": rows}


def summarise(rows: list[dict], cfg: TrainConfig) -> dict:
    """Headline numbers of a run: final and best evaluation, camera losses after half the run."""
    if not rows:
        return {"cell": cell_name(cfg), "evaluations": 0}
    half = cfg.steps // 2
    return {
        "cell": cell_name(cfg),
        "task": cfg.task, "method": cfg.method, "budget": cfg.budget, "seed": cfg.seed, "steps": cfg.steps,
        "evaluations": len(rows),
        "final_return": rows[-1]["return_mean"],
        "best_return": max(r["return_mean"] for r in rows),
        "best_success_rate": max(r["success_rate"] for r in rows),
        "camera_losses_after_half": sum(r["camera_losses"] for r in rows if r["env_steps"] > half),
        "interventions": rows[-1]["interventions"],
        "demo_steps": rows[-1]["demo_steps"],
        "train_camera_losses": rows[-1]["train_camera_losses"],
    }


def _progress(row: dict, cfg: TrainConfig) -> str:
    extra = f"lost {row['camera_losses']}" if cfg.task == "active_track" else f"success {row['success_rate']:.2f}"
    return (f"[train] step {row['env_steps']:>6}/{cfg.steps} return {row['return_mean']:8.2f} ± {row['return_std']:6.2f} "
            f"{extra} human {row['interventions']}+{row['demo_steps']} ({row['wall_s']:.0f} s)")
