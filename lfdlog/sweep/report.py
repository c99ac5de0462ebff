"""A sweep's report: Markdown tables and PNG figures from its Parquet rows.

Experiment sweeps: the efficiency per rule along each axis (mean and Student-t 95 %
CI over every trial with that value, the other axes pooled), and the entropy/heuristic
efficiency ratio per task with its paired bootstrap CI (``learner.analysis``: pairs
are trials of the same seed and initial point under the same setting), the tasks
ordered by their measured difficulty (mean demos over all rules and sources).
Re-scoring sweeps: per participant and setting, how many suggestions changed and how
the efficiency moved. Written into a new folder (``staged_new_folder``): never over
an earlier report. Both say first what computed the rows: the code's hash and the
values of every ``learner_*`` and ``guidance_*`` column, with their row counts.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..output import staged_new_folder
from .results import read_rows

EXPERIMENT_AXES = ("task", "source", "seed", "weights", "formula", "normalisation", "k_range", "k_grow", "reg", "max_demos",
                   "search", "warm_at_cap", "reproduction", "bandwidth_scale", "family")
SETTING_AXES = ("weights", "formula", "normalisation", "k_range", "k_grow", "reg", "max_demos",
                "search", "warm_at_cap", "reproduction", "bandwidth_scale", "family")
RESCORE_AXES = ("weights", "formula", "normalisation", "rule", "k_range", "k_grow", "reg", "family")


def _label(v: Any) -> str:
    if v is None:
        return "as recorded"
    if isinstance(v, (list, tuple)):
        return ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def _ci(m: float, lo: float, hi: float) -> str:
    if lo != lo:  # NaN: mean_ci gives no interval from fewer than 3 values
        return f"{m:.3f} (n < 3: no CI)"
    return f"{m:.3f} [{lo:.3f}, {hi:.3f}]"


def along_axes(rows: list[dict]) -> dict[str, list[dict]]:
    """axis -> [{value, rule, trials, mean, lo, hi}] for every axis of the rows."""
    from learner.analysis import mean_ci

    out: dict[str, list[dict]] = {}
    rules = list(dict.fromkeys(r["rule"] for r in rows))
    for axis in EXPERIMENT_AXES:
        try:
            raw = sorted({json.dumps(r.get(axis)): r.get(axis) for r in rows}.values())
        except TypeError:  # values of mixed types (or absent in older parts): keep them as they come
            raw = list({json.dumps(r.get(axis)): r.get(axis) for r in rows}.values())
        values = list(dict.fromkeys(_label(v) for v in raw))
        table = []
        for v in values:
            for rule in rules:
                eff = [r["efficiency"] for r in rows if _label(r.get(axis)) == v and r["rule"] == rule]
                if eff:
                    m, lo, hi = mean_ci(eff)
                    table.append({"value": v, "rule": rule, "trials": len(eff), "mean": m, "lo": lo, "hi": hi})
        out[axis] = table
    return out


def ratios_over_tasks(rows: list[dict]) -> list[dict]:
    """Entropy / each heuristic reading's efficiency per task, source and setting, paired."""
    import numpy as np

    from learner.analysis import paired_comparison

    rules = {r["rule"] for r in rows}
    heuristics = sorted(r for r in rules if r.startswith("heuristic"))
    if "entropy" not in rules or not heuristics:
        return []
    difficulty = {t: float(np.mean([r["n_demos"] for r in rows if r["task"] == t])) for t in {r["task"] for r in rows}}
    varying = [a for a in SETTING_AXES if len({_label(r.get(a)) for r in rows}) > 1]  # the setting column names only these
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["source"], tuple(_label(r.get(a)) for a in varying)), []).append(r)
    out = []
    for (task, source, setting), rs in groups.items():
        for h in heuristics:
            with np.errstate(invalid="ignore", divide="ignore"):  # a heuristic with efficiency 0 has no ratio: NaN, said as such
                c = paired_comparison(rs, ("entropy", source), (h, source))
            if c is None:
                continue
            out.append({"task": task, "difficulty_mean_demos": difficulty[task], "source": source, "heuristic": h,
                        "setting": dict(zip(varying, setting)), "ratio": c["ratio"], "lo": c["ratio_ci95"][0],
                        "hi": c["ratio_ci95"][1], "pairs": c["pairs"]})
    return sorted(out, key=lambda x: (x["difficulty_mean_demos"], x["task"], x["source"], x["heuristic"]))


def rescore_changes(rows: list[dict]) -> list[dict]:
    """Per participant and setting: sessions, learner updates, changed suggestions, mean
    efficiency before and after, and the change of the mean in %."""
    import numpy as np

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        setting = "; ".join(f"{a}={_label(r[a])}" for a in RESCORE_AXES if r.get(a) is not None) or "as recorded"
        groups.setdefault((r["participant"], r["group"], setting), []).append(r)
    out = []
    for (pid, group, setting), rs in sorted(groups.items()):
        before = [r["efficiency_before"] for r in rs if r["efficiency_before"] is not None]
        after = [r["efficiency_after"] for r in rs if r["efficiency_after"] is not None]
        b, a = (float(np.mean(before)) if before else float("nan")), (float(np.mean(after)) if after else float("nan"))
        out.append({"participant": pid, "group": group, "setting": setting, "sessions": len(rs),
                    "updates": int(sum(r["n_updates"] for r in rs)),
                    "changed_suggestions": int(sum(r["changed_suggestions"] for r in rs)),
                    "efficiency_before": b, "efficiency_after": a,
                    "change_percent": (a - b) / b * 100 if b and b == b and a == a else float("nan")})
    return out


def settings_used(rows: list[dict]) -> dict[str, dict[str, int]]:
    """Each settings column (``lfdlog.sweep.columns``) -> its values (as labels) -> rows;
    a column the rows do not have (a part written before it existed) is "absent"."""
    from .columns import fields

    out: dict[str, dict[str, int]] = {}
    for name, _type in fields():
        counts: dict[str, int] = {}
        for r in rows:
            v = _label(r[name]) if name in r else "absent"
            counts[v] = counts.get(v, 0) + 1
        out[name] = dict(sorted(counts.items(), key=lambda kv: -kv[1]))
    return out


def _settings_lines(used: dict[str, dict[str, int]], code: str) -> list[str]:
    lines = ["", "## What computed these rows", "",
             f"Code {code or 'not recorded'} (`code.sha256`: the learner and the lfdlog modules that compute cells). "
             "The learner's and the guidance settings each row ran with (its `learner_*` and `guidance_*` columns; "
             "the demo libraries' settings are in `library_settings`, `proxy_library_settings`):", "",
             "| setting | value (rows) |", "| --- | --- |"]
    for name, counts in used.items():
        if name.startswith(("learner_", "guidance_")):
            lines.append(f"| {name} | " + "; ".join(f"{v} ({n})" for v, n in counts.items()) + " |")
    return lines


def _plot_axes(tables: dict[str, list[dict]], path: Path) -> None:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [a for a, t in tables.items() if len({x["value"] for x in t}) > 1] or ["task"]
    fig, axs = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.6), squeeze=False)
    for ax, axis in zip(axs[0], shown):
        t = tables[axis]
        values = list(dict.fromkeys(x["value"] for x in t))
        rules = list(dict.fromkeys(x["rule"] for x in t))
        for j, rule in enumerate(rules):
            xs = [values.index(x["value"]) + (j - (len(rules) - 1) / 2) * 0.08 for x in t if x["rule"] == rule]
            m = [x["mean"] for x in t if x["rule"] == rule]
            err = np.nan_to_num([[x["mean"] - x["lo"] for x in t if x["rule"] == rule], [x["hi"] - x["mean"] for x in t if x["rule"] == rule]])
            ax.errorbar(xs, m, yerr=err, marker="o", capsize=3, label=rule)
        ax.set_xticks(range(len(values)), values, rotation=30, ha="right", fontsize=8)
        ax.set_xlabel(axis)
        ax.set_ylabel("efficiency (mean, 95 % CI)")
    axs[0][0].legend(fontsize=8)
    fig.suptitle("Efficiency per rule along each axis of the sweep")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_ratios(ratios: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    def key(r: dict) -> tuple:
        return (r["source"], r["heuristic"], ", ".join(f"{k} {_label(v)}" for k, v in r["setting"].items()))

    series = list(dict.fromkeys(key(r) for r in ratios))
    xs_all = sorted({r["difficulty_mean_demos"] for r in ratios})
    step = 0.015 * ((xs_all[-1] - xs_all[0]) or 1.0)
    for j, k in enumerate(series):  # side by side around each task's difficulty
        rs = [r for r in ratios if key(r) == k and math.isfinite(r["ratio"])]
        xs = [r["difficulty_mean_demos"] + (j - (len(series) - 1) / 2) * step for r in rs]
        lo = [r["ratio"] - r["lo"] if r["lo"] == r["lo"] else 0 for r in rs]
        hi = [r["hi"] - r["ratio"] if r["hi"] == r["hi"] else 0 for r in rs]
        ax.errorbar(xs, [r["ratio"] for r in rs], yerr=[lo, hi], marker="o", capsize=3, linestyle="none",
                    label=f"{k[0]} demos, entropy / {k[1]}" + (f" ({k[2]})" if k[2] else ""))
    tasks = {}
    for r in ratios:
        tasks.setdefault(r["difficulty_mean_demos"], set()).add(r["task"])
    ax.set_xticks(list(tasks), [f"{'/'.join(sorted(t))}\n{d:.2f}" for d, t in tasks.items()], fontsize=8)
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_xlabel("task difficulty: mean demos over all rules and sources")
    ax.set_ylabel("efficiency ratio (paired bootstrap 95 % CI)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_changes(changes: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = list(dict.fromkeys(c["setting"] for c in changes))
    pids = list(dict.fromkeys(c["participant"] for c in changes))
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    w = 0.8 / max(1, len(settings))
    for j, s in enumerate(settings):
        cs = {c["participant"]: c for c in changes if c["setting"] == s}
        xs = [i + j * w for i in range(len(pids))]
        axs[0].bar(xs, [cs[p]["changed_suggestions"] / max(1, cs[p]["updates"]) if p in cs else 0 for p in pids], w, label=s)
        axs[1].bar(xs, [cs[p]["change_percent"] if p in cs else 0 for p in pids], w, label=s)
    for ax, title in zip(axs, ("share of learner updates whose suggestion changed", "efficiency change of the mean, %")):
        ax.set_xticks([i + 0.4 - w / 2 for i in range(len(pids))], pids, fontsize=8)
        ax.set_title(title, fontsize=9)
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(sweep_dir: str | Path, out: str | Path | None = None) -> Path:
    """``report.md``, ``report.json`` and PNG figures in a new folder (default DIR/report)."""
    from ..study.plan import refuse_in_sessions

    target = Path(out) if out else Path(sweep_dir) / "report"
    refuse_in_sessions(target, "the report")
    rows = read_rows(sweep_dir)
    kind = rows[0]["kind"]
    lines = [f"# Sweep report: {Path(sweep_dir).name}", "", f"{len(rows)} rows ({kind}); every number below is measured from them."]
    code_file = Path(sweep_dir) / "code.sha256"
    code = code_file.read_text(encoding="utf-8").strip() if code_file.is_file() else ""
    used = settings_used(rows)
    lines += _settings_lines(used, code)
    data: dict[str, Any] = {"kind": kind, "rows": len(rows), "code_sha256": code, "settings": used}
    with staged_new_folder(target) as tmp:
        if kind == "experiment":
            tables = along_axes(rows)
            ratios = ratios_over_tasks(rows)
            data.update(along_axes=tables, ratios=ratios)
            lines += ["", "## Efficiency per rule along each axis", "",
                      "Mean efficiency (efficacy / demos) and its Student-t 95 % CI over the trials with each value, the other axes pooled.", ""]
            for axis, t in tables.items():
                rules = list(dict.fromkeys(x["rule"] for x in t))
                lines += [f"### {axis}", "", "| " + axis + " | " + " | ".join(rules) + " |", "|" + " --- |" * (len(rules) + 1)]
                for v in dict.fromkeys(x["value"] for x in t):
                    cells = {x["rule"]: f"{_ci(x['mean'], x['lo'], x['hi'])} (n={x['trials']})" for x in t if x["value"] == v}
                    lines.append(f"| {v} | " + " | ".join(cells.get(r, "-") for r in rules) + " |")
                lines.append("")
            _plot_axes(tables, tmp / "efficiency-axes.png")
            lines += ["![efficiency per rule along each axis](efficiency-axes.png)", ""]
            lines += ["## Entropy / heuristic efficiency over task difficulty", ""]
            if ratios:
                lines += ["Paired over the trials of the same seed and initial point (BCa bootstrap; no CI from fewer than 3 pairs). "
                          "Difficulty: mean demos of every trial of the task.", "",
                          "| task | difficulty (mean demos) | source | heuristic | setting | ratio [95 % CI] | pairs |",
                          "| --- | --- | --- | --- | --- | --- | --- |"]
                for r in ratios:
                    setting = ", ".join(f"{k} {_label(v)}" for k, v in r["setting"].items()) or "-"
                    ratio = (f"{r['ratio']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}]" if r["lo"] == r["lo"] else f"{r['ratio']:.2f} (no CI)") \
                        if r["ratio"] == r["ratio"] and abs(r["ratio"]) != float("inf") else "none (heuristic efficiency 0)"
                    lines.append(f"| {r['task']} | {r['difficulty_mean_demos']:.2f} | {r['source']} | {r['heuristic']} | {setting} | "
                                 f"{ratio} | {r['pairs']} |")
                _plot_ratios(ratios, tmp / "ratio-difficulty.png")
                lines += ["", "![entropy / heuristic over difficulty](ratio-difficulty.png)", ""]
            else:
                lines += ["No ratio: the sweep needs the entropy rule and a heuristic rule.", ""]
        else:
            changes = rescore_changes(rows)
            data.update(changes=changes)
            n_sim = sum(bool(r.get("simulated")) for r in rows)
            simulated = f" {n_sim} of {len(rows)} rows re-score SIMULATED participants' sessions: those numbers are simulations." if n_sim else ""
            lines += ["", "## Suggestions and efficiency per participant under each setting", "",
                      "The teacher's recorded demos are replayed; only the learner's output is computed again (`lfdlog rescore`). "
                      "Efficiency = final efficacy / recorded demos, mean over the participant's sessions." + simulated, "",
                      "| participant | group | setting | sessions | updates | changed suggestions | efficiency before | after | change |",
                      "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
            for c in changes:
                lines.append(f"| {c['participant']} | {c['group']} | {c['setting']} | {c['sessions']} | {c['updates']} | "
                             f"{c['changed_suggestions']} | {c['efficiency_before']:.3f} | {c['efficiency_after']:.3f} | "
                             f"{c['change_percent']:+.1f} % |")
            _plot_changes(changes, tmp / "rescore-changes.png")
            lines += ["", "![changes per participant](rescore-changes.png)", ""]
        (tmp / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
        (tmp / "report.json").write_text(json.dumps(data, indent=1, default=str), encoding="utf-8")
    return target
