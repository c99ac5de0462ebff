"""Static figures (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_experiment(summary: dict, path: str | Path, title: str = "") -> None:
    """Mean efficiency with 95 % CI per rule and demo source, like the paper's Fig. 5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = summary["groups"]
    rules = list(dict.fromkeys(g["rule"] for g in groups))
    sources = list(dict.fromkeys(g["source"] for g in groups))
    by = {(g["rule"], g["source"]): g for g in groups}
    width = 0.8 / max(len(rules), 1)
    fig, ax = plt.subplots(figsize=(1.8 + 1.4 * len(sources) * max(len(rules), 2) / 2, 4))
    for k, rule in enumerate(rules):
        xs, ys, err = [], [], [[], []]
        for s, source in enumerate(sources):
            g = by.get((rule, source))
            if g is None:
                continue
            xs.append(s + (k - (len(rules) - 1) / 2) * width)
            ys.append(g["efficiency_mean"])
            lo, hi = g["efficiency_ci95"]
            err[0].append(g["efficiency_mean"] - lo)
            err[1].append(hi - g["efficiency_mean"])
        ax.bar(xs, ys, width, yerr=np.array(err), capsize=3, label=rule)
    ax.set_xticks(range(len(sources)), [f"{s} demos" for s in sources])
    ax.set_ylabel("robot learning efficiency (efficacy / demos)")
    ax.set_title(title or "Mean efficiency and 95 % CI per guidance rule")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
