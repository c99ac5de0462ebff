"""Static figures (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Sequence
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


def plot_session_state(state, path: str | Path, demos: Sequence[tuple[str, np.ndarray]] = (), title: str = "") -> None:
    """The maze, the active demonstrations (source, (N, 2) path), per-point success
    (blue) / failure (red), the entropy heatmap and the suggested point of a replayed
    session state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    from learner.task import Ball, Box, task_from_dict

    if state.header is None:
        raise ValueError("the session state has no header: nothing to draw")
    task = task_from_dict(state.header.task)
    pts = task.grid_points()[:, :2]
    dx, dy = task.grid.spacing
    fig, axes = plt.subplots(1, 2, figsize=(9, 6.5), sharey=True)
    for ax, what in zip(axes, ("outcome", "entropy")):
        ws = task.workspace
        ax.add_patch(Rectangle(ws.lower[:2], ws.upper[0] - ws.lower[0], ws.upper[1] - ws.lower[1], fill=False, color="0.6"))
        for ob in task.obstacles:
            if isinstance(ob, Box):
                hx, hy = 0.5 * np.asarray(ob.size[:2])
                c, s = np.cos(ob.yaw), np.sin(ob.yaw)
                corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ np.array([[c, s], [-s, c]]) + ob.center[:2]
                ax.add_patch(Polygon(corners, color="0.15"))
            elif isinstance(ob, Ball):
                ax.add_patch(plt.Circle(ob.center[:2], ob.radius, color="0.15"))
        ax.set_aspect("equal")
        ax.set_xlim(ws.lower[0] - 0.02, ws.upper[0] + 0.02)
        ax.set_ylim(ws.lower[1] - 0.02, ws.upper[1] + 0.02)
        ax.set_xlabel("x (m)")
        fixed = (task.goal if task.grid_varies == "start" else task.start).points()[0]
        ax.plot(*fixed[:2], marker="*", color="tab:green", markersize=14)
        if what == "outcome":
            ax.set_ylabel("y (m)")
            if state.evaluation is not None:
                ok = np.array(state.evaluation.success)
                ax.scatter(pts[ok, 0], pts[ok, 1], s=40, color="tab:blue", label="success")
                ax.scatter(pts[~ok, 0], pts[~ok, 1], s=40, color="tab:red", label="failure")
                ax.set_title(f"efficacy {state.evaluation.efficacy:.2f} with {state.evaluation.n_demos} demos")
                ax.legend(loc="upper left", fontsize=8)
            else:
                ax.scatter(pts[:, 0], pts[:, 1], s=20, color="0.7")
                ax.set_title("no evaluation yet")
        else:
            if state.entropy is not None:
                ent = np.array(state.entropy.entropy)
                cmap = plt.get_cmap("viridis")
                top = ent.max() if ent.max() > 0 else 1.0
                for (x, y), e in zip(pts, ent):
                    ax.add_patch(Rectangle((x - 0.45 * dx, y - 0.45 * dy), 0.9 * dx, 0.9 * dy, color=cmap(e / top)))
                sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, top))
                fig.colorbar(sm, ax=ax, fraction=0.05, label=f"entropy ({state.entropy.formula}, nats)")
                ax.set_title("entropy heatmap")
            if state.suggestion is not None:
                ax.scatter(*state.suggestion.point[:2], s=160, facecolors="none", edgecolors="gold", linewidths=2.5, label="suggested")
                ax.legend(loc="upper left", fontsize=8)
        for source, xy in demos:
            ax.plot(xy[:, 0], xy[:, 1], lw=1.2, color={"planner": "tab:green", "expert": "tab:orange"}.get(source, "tab:purple"))
    fig.suptitle(title or f"session {state.session_id} at seq {state.last_seq} ({state.phase})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
