"""Where the time of one learner update goes, on this machine (results/learner-speed/README.md).

    .venv/bin/python results/learner-speed/profile_update.py [CODE_ROOT]

CODE_ROOT (default: this checkout) is the tree whose common/ and proctor/ are imported, so the same
script profiles an older commit unpacked elsewhere (`git archive <commit> common proctor | tar -x -C DIR`).
All times are this process's CPU time (time.process_time, one torch thread), so other jobs on a
shared machine slow them less than they slow wall-clock times.
"""
import sys
import time
from pathlib import Path

sys.path.insert(0, sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).resolve().parents[2]))

import torch  # noqa: E402
from torch.profiler import ProfilerActivity, profile  # noqa: E402

from common.learner import Learner, LearnerConfig  # noqa: E402
from proctor.bench_learner import _our_learner, _random_transitions  # noqa: E402

MATMULS = ("aten::mm", "aten::addmm", "aten::baddbmm", "aten::bmm")


def flops(name: str, shapes) -> int:
    """2·M·K·N (times the batch) of one matmul call from its recorded input shapes."""
    if name == "aten::mm":
        return 2 * shapes[0][0] * shapes[0][1] * shapes[1][1]
    if name == "aten::addmm":
        return 2 * shapes[1][0] * shapes[1][1] * shapes[2][1]
    if name == "aten::baddbmm":
        return 2 * shapes[1][0] * shapes[1][1] * shapes[1][2] * shapes[2][2]
    return 2 * shapes[0][0] * shapes[0][1] * shapes[0][2] * shapes[1][2]


def replay_op(name: str, shapes):
    """A closure running the same matmul (same shapes, random data, out= buffer) alone."""
    t = [torch.randn(s) if s else None for s in shapes[:3]]
    if name == "aten::mm":
        out = torch.empty(shapes[0][0], shapes[1][1])
        return lambda: torch.mm(t[0], t[1], out=out)
    if name == "aten::addmm":
        out = torch.empty(shapes[1][0], shapes[2][1])
        return lambda: torch.addmm(t[0], t[1], t[2], out=out)
    if name == "aten::baddbmm":
        out = torch.empty(shapes[1][0], shapes[1][1], shapes[2][2])
        return lambda: torch.baddbmm(t[0], t[1], t[2], out=out)
    out = torch.empty(shapes[0][0], shapes[0][1], shapes[1][2])
    return lambda: torch.bmm(t[0], t[1], out=out)


def cpu_ms(fn, n: int, repeats: int = 7) -> float:
    """Median CPU milliseconds per call of fn() over `repeats` blocks of n calls."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(n):
            fn()
        times.append((time.process_time() - t) / n * 1e3)
    return sorted(times)[len(times) // 2]


def update_vs_matmuls(method: str) -> None:
    learner = _our_learner(method, 10, 3, 1)
    learner.update(20)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        learner.update(1)
    calls = [(e.name, e.input_shapes) for e in prof.events() if e.name in MATMULS]
    ops = [replay_op(n, s) for n, s in calls]
    gflop = sum(flops(n, s) for n, s in calls) / 1e9
    update = cpu_ms(lambda: learner.update(10), 1) / 10
    alone = cpu_ms(lambda: [op() for op in ops], 10)
    print(f"{method:9s} {len(calls)} matmul calls, {gflop:.3f} GFLOP per update; update {update:.2f} ms CPU "
          f"({1e3 / update:.0f}/s); the same matmuls alone {alone:.2f} ms ({gflop / alone * 1e3:.0f} GFLOP/s); "
          f"everything else {100 * (update - alone) / update:.0f}% of the update")


def fixed_overhead(method: str) -> float:
    """CPU ms per update at hidden 8x8, batch 8: almost no FLOPs, the Python + dispatch cost."""
    learner = Learner(10, 3, LearnerConfig(method=method, hidden=(8, 8), batch_size=8, learning_starts=0,
                                           buffer_capacity=2000, disc_min_human=8))
    learner.ingest(_random_transitions(2000, 10, 3, 0.0 if method == "sac" else 0.2, 0))
    learner.update(50)
    return cpu_ms(lambda: learner.update(100), 1) / 100


def op_tables(method: str, updates: int = 200) -> None:
    learner = _our_learner(method, 10, 3, 1)
    learner.update(20)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        learner.update(updates)
    print(f"\n{method}: torch.profiler over {updates} updates (self CPU time by op; wall time under the profiler)")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=18))
    print(f"{method}: matmuls by shape (per update)")
    rows = {}
    for e in prof.events():
        if e.name in MATMULS:
            key = (e.name, str(e.input_shapes))
            r = rows.setdefault(key, [0, 0.0, flops(e.name, e.input_shapes)])
            r[0] += 1
            r[1] += e.cpu_time_total
    for (name, shapes), (count, us, f) in sorted(rows.items(), key=lambda kv: -kv[1][1])[:16]:
        print(f"  {name:14s} {count / updates:4.1f} calls {us / updates / 1e3:6.3f} ms {f * count / us / 1e3:6.1f} GFLOP/s  {shapes}")


def main() -> None:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    a, b, out = torch.randn(256, 256), torch.randn(256, 256), torch.empty(256, 256)
    peak = 2 * 256 ** 3 / cpu_ms(lambda: torch.mm(a, b, out=out), 200) / 1e6
    print(f"torch {torch.__version__}, one thread: sgemm 256x256x256 {peak:.0f} GFLOP/s (CPU time)")
    for method in ("sac", "gail_sac"):
        update_vs_matmuls(method)
    for method in ("sac", "gail_sac"):
        print(f"{method:9s} fixed cost per update (hidden 8x8, batch 8): {fixed_overhead(method):.2f} ms CPU")
    op_tables("gail_sac")


if __name__ == "__main__":
    main()
