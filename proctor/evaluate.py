"""`proctor eval`: evaluate a trained policy from either topology's checkpoint, as the mean action and sampled.

Every evaluation during training scores the deterministic policy tanh(μ(s)) (services/evaluator/core.py).
A tanh-Gaussian policy can have a fixed point where tanh(μ) stops and its samples do not: on
GauzeRetrieve the mean action can hover above the gauze with the jaw open, while the sampled policy,
which is the one that collected the training data, still grasps and lifts (results/ablations/notes.md).
This command scores a checkpoint both ways on the evaluator's own seeds, so the two can be told apart.

Sources (a file, or a run directory holding one):
- `proctor train`: `checkpoint.pt`; a finished run keeps its final actor weights (`policy`), a run in
  progress its whole learner;
- `proctor up`: the learner service's `learner.pt` (in a run directory: `learner/learner.pt`).

Output: one JSON object: the source, task, policy version and env steps it was trained on, and per
mode (`deterministic`, `sampled`) the evaluator's figures: return_mean, return_std, episodes,
camera_losses, success_rate.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

MODES = ("deterministic", "sampled")


class CheckpointError(ValueError):
    """A path that holds no policy this command can read."""


def find_checkpoint(path: str | Path) -> Path:
    """The checkpoint file `path` names, or the one in the run directory it names."""
    from proctor.train import CHECKPOINT_NAME
    from services.learner.core import CHECKPOINT_NAME as LEARNER_CHECKPOINT

    p = Path(path)
    if p.is_file():
        return p
    if p.is_dir():
        for candidate in (p / CHECKPOINT_NAME, p / LEARNER_CHECKPOINT, p / "learner" / LEARNER_CHECKPOINT):
            if candidate.is_file():
                return candidate
        raise CheckpointError(f"{p} holds no {CHECKPOINT_NAME}, {LEARNER_CHECKPOINT} or learner/{LEARNER_CHECKPOINT}")
    raise CheckpointError(f"{p} does not exist")


def load_policy(path: str | Path) -> dict:
    """Read a checkpoint: {source, task, weights (actor parameters as numpy), policy_version, env_steps}."""
    import torch

    ckpt = find_checkpoint(path)
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
    except Exception as exc:  # a torn or foreign file: torch raises several kinds
        raise CheckpointError(f"{ckpt} is not a readable checkpoint: {exc}") from exc
    if not isinstance(state, dict):
        raise CheckpointError(f"{ckpt} is not a Proctor checkpoint")
    protocol = run_protocol(state)
    if "policy" in state:  # a finished `proctor train` run
        p = state["policy"]
        return {"source": str(ckpt), "task": p["task"], "weights": p["weights"],
                "policy_version": p["policy_version"], "env_steps": p["env_steps"], **protocol}
    if state.get("complete"):
        raise CheckpointError(f"{ckpt} is a finished run from before its final policy was kept; "
                              "run it again to have it")
    service = state["run"]["learner"] if "run" in state else state  # train in progress, or up's learner.pt
    if not isinstance(service, dict) or "learner" not in service or "task" not in service:
        raise CheckpointError(f"{ckpt} is not a Proctor checkpoint (no learner state)")
    learner_state = service["learner"]
    weights = {k: v.detach().cpu().numpy() for k, v in learner_state["actor"].items()}
    counters = learner_state["counters"]  # policy version = updates; env steps = transitions ingested
    return {"source": str(ckpt), "task": service["task"], "weights": weights,
            "policy_version": int(counters["updates"]), "env_steps": int(counters["ingested"]), **protocol}


def run_protocol(state: dict) -> dict:
    """The evaluation protocol a `proctor train` checkpoint's run used (episodes, episode length); empty
    for `proctor up`'s learner checkpoint, whose evaluator is another service (the task's protocol then)."""
    cfg = state.get("config")  # a train checkpoint's TrainConfig (resolved); up's learner.pt has the learner's
    if not isinstance(cfg, dict) or "eval_episodes" not in cfg:
        return {}
    return {"eval_episodes": cfg["eval_episodes"], "eval_episode_steps": cfg.get("eval_episode_steps")}


def evaluate(loaded: dict, episodes: int | None = None, modes=MODES, seed: int = 0,
             episode_steps: int | None = None) -> dict:
    """Score the loaded policy per mode on the evaluator's seeds (`common.evaluation.eval_seeds`).

    episodes / episode_steps: none takes the run's own evaluation protocol when the checkpoint says it
    (`proctor train`'s), else the task's (`common.tasks.task_spec`).
    seed: the sampled mode's noise stream.
    """
    from common.envs import make
    from common.evaluation import eval_seeds, evaluate_policy
    from common.learner import Policy
    from common.tasks import task_spec

    unknown = sorted(set(modes) - set(MODES))
    if unknown or not modes:
        raise ValueError(f"modes must be among {MODES}, got {list(modes)}")
    spec = task_spec(loaded["task"])
    if episodes is None:
        episodes = loaded.get("eval_episodes") or spec.eval_episodes
    if episode_steps is None:
        episode_steps = loaded["eval_episode_steps"] if "eval_episodes" in loaded else spec.eval_episode_steps
    seeds = eval_seeds(episodes)
    env = make(spec.name).unwrapped
    try:
        out = {k: loaded[k] for k in ("source", "task", "policy_version", "env_steps")}
        out["episodes"] = episodes
        weights = {k: np.asarray(v, dtype=np.float32) for k, v in loaded["weights"].items()}
        for mode in modes:
            # one Policy per mode: each mode's noise stream starts at `seed`, whatever modes ran before it
            policy = Policy.from_weights(weights, seed=seed)
            deterministic = mode == "deterministic"
            out[mode] = evaluate_policy(env, lambda obs: policy.act(obs, deterministic=deterministic), seeds,
                                        episode_steps or None)
        return out
    finally:
        env.close()


def final_policy_scores(run_dir: str | Path, episodes: int | None = None, log=print) -> dict | None:
    """A finished run's final policy scored both ways (`evaluate` on the run's own evaluation protocol), for its cell
    record; None, logged, when the run directory holds no policy."""
    try:
        out = evaluate(load_policy(run_dir), episodes)
    except CheckpointError as exc:
        log(f"[eval] no final policy scores: {exc}")
        return None
    out.pop("source")
    return out


def final_policy_figure(records: list[dict], key: str = "return_mean") -> str:
    """'mean action / sampled (n)' over the records whose `final_policy` was scored; '—' if none."""
    scored = [r["final_policy"] for r in records if r.get("final_policy")]
    if not scored:
        return "—"
    det = np.mean([f["deterministic"][key] for f in scored])
    sam = np.mean([f["sampled"][key] for f in scored])
    digits = 2 if key == "success_rate" else 1
    return f"{det:.{digits}f} / {sam:.{digits}f} ({len(scored)})"


def add_arguments(parser) -> None:
    parser.add_argument("path", help="a checkpoint file, or a run directory (proctor train's, or proctor up's)")
    parser.add_argument("--episodes", type=int, help="episodes per mode (default: the task's evaluation)")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, among {','.join(MODES)}")
    parser.add_argument("--seed", type=int, default=0, help="the sampled mode's noise stream")


def main(args) -> int:
    try:
        loaded = load_policy(args.path)
        out = evaluate(loaded, args.episodes, [m for m in args.modes.split(",") if m], args.seed)
    except (CheckpointError, ValueError, KeyError) as exc:
        print(f"[eval] {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0
