"""Static figures (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def plot_demos_to_90(analyses: dict[str, dict], path: str | Path, cap: int) -> None:
    """Per task, the distribution of demos to 90 % per rule and source (dots sized by
    count; trials that hit the cap at ``cap`` + 1), and mean efficiency with 95 % CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(analyses)
    fig, axes = plt.subplots(2, len(names), figsize=(max(5.0, 4.2 * len(names)), 7.5), squeeze=False)
    colours = {"planner": "tab:green", "expert": "tab:orange"}
    for col, name in enumerate(names):
        cells = analyses[name]["cells"]
        rules = list(dict.fromkeys(c["rule"] for c in cells))
        top, bottom = axes[0][col], axes[1][col]
        for c in cells:
            k = rules.index(c["rule"])
            dx = -0.15 if c["source"] == "planner" else 0.15
            counts = dict(c["demos_to_90_counts"])
            capped = round(c["cap_hit_rate"] * c["trials"])
            if capped:
                counts[cap + 1] = capped
            for n, m in counts.items():
                top.scatter(k + dx, int(n), s=12 + 240 * m / c["trials"], color=colours.get(c["source"], "tab:purple"), alpha=0.7)
            lo, hi = c["efficiency_ci95"]
            m = c["efficiency_mean"]
            bottom.errorbar(k + dx, m, yerr=[[m - lo], [hi - m]], fmt="o", capsize=3, color=colours.get(c["source"], "tab:purple"))
        labels = [r + (" (oracle)" if any(c["oracle"] for c in cells if c["rule"] == r) else "") for r in rules]
        for ax in (top, bottom):
            ax.set_xticks(range(len(rules)), labels, rotation=30, ha="right", fontsize=8)
            ax.grid(axis="y", alpha=0.3)
        top.set_title(f"{name}: demos to 90 % (dot area: share of trials)")
        top.set_ylabel(f"demos (cap {cap}; {cap + 1} = cap hit)")
        bottom.set_ylabel("efficiency (efficacy / demos), mean and 95 % CI")
    for source, colour in colours.items():
        axes[0][0].scatter([], [], color=colour, label=f"{source} demos")
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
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
                from learner.entropy import FORMULA_MAX

                # The formula's own top, not the map's: the same colour means the same entropy in every map.
                top = FORMULA_MAX.get(state.entropy.formula, float(ent.max()) or 1.0)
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
