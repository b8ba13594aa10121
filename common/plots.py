"""Plots of runs and experiments (matplotlib, Agg backend, PNG files)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

METHOD_LABELS = {"sac": "SAC", "hi_sac": "HI-SAC", "ia_sac": "IA-SAC", "gail_sac": "GAIL-SAC (ours)"}
METHOD_COLOURS = {"sac": "#7f7f7f", "hi_sac": "#1f77b4", "ia_sac": "#2ca02c", "gail_sac": "#d62728"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curve(rows: Sequence[Mapping], path: Path, title: str = "") -> None:
    """Evaluation return (mean ± std over evaluation episodes) against env steps of one run."""
    if not rows:
        return
    plt = _pyplot()
    x = np.array([r["env_steps"] for r in rows])
    y = np.array([r["return_mean"] for r in rows])
    s = np.array([r["return_std"] for r in rows])
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    ax.plot(x, y, color="#d62728")
    ax.fill_between(x, y - s, y + s, color="#d62728", alpha=0.2)
    ax.set(xlabel="env steps", ylabel="evaluation return", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_curves_by_method(curves: Mapping[str, Sequence[Sequence[Mapping]]], path: Path, title: str) -> None:
    """Mean ± std across seeds of each method's evaluation returns (the paper's Fig. 5)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for method, runs in curves.items():
        runs = [r for r in runs if r]
        if not runs:
            continue
        n = min(len(r) for r in runs)
        x = np.array([row["env_steps"] for row in runs[0][:n]])
        Y = np.array([[row["return_mean"] for row in r[:n]] for r in runs])
        mean, std = Y.mean(0), Y.std(0)
        colour = METHOD_COLOURS.get(method)
        ax.plot(x, mean, label=f"{METHOD_LABELS.get(method, method)} (n={len(runs)})", color=colour)
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.18)
    ax.set(xlabel="env steps", ylabel="evaluation return", title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_box(values: Mapping[str, Sequence[float]], path: Path, title: str, ylabel: str) -> None:
    """A box plot per method over seeds (the paper's Fig. 6), with the points on top."""
    plt = _pyplot()
    methods = [m for m in values if len(values[m])]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.boxplot([values[m] for m in methods], tick_labels=[METHOD_LABELS.get(m, m) for m in methods])
    for i, m in enumerate(methods, start=1):
        ax.scatter(np.full(len(values[m]), i), values[m], color=METHOD_COLOURS.get(m), zorder=3, s=14)
    ax.set(title=title, ylabel=ylabel)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_bars(values: Mapping[str, Mapping[int, Sequence[float]]], path: Path, title: str, ylabel: str) -> None:
    """Grouped bars (mean ± std over seeds) per budget and method (the paper's Fig. 7)."""
    plt = _pyplot()
    budgets = sorted({b for per in values.values() for b in per})
    methods = list(values)
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for j, m in enumerate(methods):
        means = [np.mean(values[m][b]) if values[m].get(b) else 0.0 for b in budgets]
        stds = [np.std(values[m][b]) if values[m].get(b) else 0.0 for b in budgets]
        xs = np.arange(len(budgets)) + (j - (len(methods) - 1) / 2) * width
        ax.bar(xs, means, width, yerr=stds, capsize=3, label=METHOD_LABELS.get(m, m), color=METHOD_COLOURS.get(m))
    ax.set_xticks(np.arange(len(budgets)), [str(b) for b in budgets])
    ax.set(xlabel="human intervention steps", ylabel=ylabel, title=title, ylim=(0, 1.05))
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
