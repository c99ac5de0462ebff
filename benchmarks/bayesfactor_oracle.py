"""Build the BayesFactor oracle fixture (tests/data/bayesfactor_oracle.json) and print
learner.bayes beside R's BayesFactor on every data set.

    python benchmarks/bayesfactor_oracle.py --experiment EXP.json --study REPORT.json [--write]

EXP.json is an ``lfdlog experiment --json`` output, REPORT.json a ``lfdlog study report``'s
report.json: their rows become data sets for (a) the 2 x 2 as independent groups, (b) with
initial point x library as a random block, (c) the mixed design, (d) the t-tests. Seeded
synthetic data sets add one per design. R runs tests/bayesfactor_oracle.R (anovaBF's default
"auto" sampler, and "importance" and "simple" beside it), 100000 iterations.
Without ``--write`` it prints the table only (from the fixture when it exists).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FIXTURE = ROOT / "tests" / "data" / "bayesfactor_oracle.json"
NESTED = FIXTURE.with_name("bayesfactor_oracle_nested.json")  # the nested library design (2026-12-22)
R_SCRIPT = ROOT / "tests" / "bayesfactor_oracle.R"


def experiment_sets(path: Path, name: str) -> list[dict]:
    rows = json.loads(path.read_text())["tasks"]["maze"]["trials"]
    rows = [r for r in rows if r["rule"] in ("entropy", "heuristic")]
    y = [r["efficiency"] for r in rows]
    f = {"rule": [r["rule"] for r in rows], "source": [r["source"] for r in rows],
         "block": [f"s{r['seed']}p{r['initial_point']}" for r in rows]}
    src = f"lfdlog experiment rows ({path.name}), rules entropy/heuristic"
    return [{"name": f"{name}-independent", "kind": "anova", "source": src, "y": y, "factors": {k: f[k] for k in ("rule", "source")},
             "fixed": ["rule", "source"], "random": []},
            {"name": f"{name}-block", "kind": "anova", "source": src, "y": y, "factors": f, "fixed": ["rule", "source"], "random": ["block"]}]


def study_sets(path: Path, name: str) -> list[dict]:
    rep = json.loads(path.read_text())
    rows = rep["rows"]
    by = {(r["participant"], r["phase"]): r for r in rows}
    pids = sorted({p for p, ph in by if (p, "baseline") in by and (p, "retention") in by})
    y = [by[(p, ph)]["efficiency"] for p in pids for ph in ("baseline", "retention")]
    f = {"phase": [ph for _ in pids for ph in ("baseline", "retention")],
         "group": [by[(p, "baseline")]["group"] for p in pids for _ in (0, 1)],
         "participant": [p for p in pids for _ in (0, 1)]}
    src = f"lfdlog study report rows ({path.parent.name}/report.json)"
    out = [{"name": f"{name}-mixed", "kind": "anova", "source": src, "y": y, "factors": f, "fixed": ["phase", "group"], "random": ["participant"]}]
    groups = sorted({r["group"] for r in rows})
    tr = {g: [r["efficiency"] for r in rows if r["group"] == g and r["phase"] == "transfer"] for g in groups}
    out.append({"name": f"{name}-transfer-independent", "kind": "ttest", "type": "independent", "source": src, "x": tr[groups[0]], "y": tr[groups[1]]})
    g0 = [p for p in pids if by[(p, "baseline")]["group"] == groups[0]]
    out.append({"name": f"{name}-retention-paired", "kind": "ttest", "type": "paired", "source": src,
                "x": [by[(p, "retention")]["efficiency"] for p in g0], "y": [by[(p, "baseline")]["efficiency"] for p in g0]})
    return out


def synthetic_sets(seed: int = 20261221) -> list[dict]:
    rng = np.random.default_rng(seed)
    src = f"synthetic, numpy default_rng({seed})"
    out = []
    # (a) an unbalanced 2 x 2 of independent groups
    cells = [("e", "p", 9), ("e", "x", 7), ("h", "p", 8), ("h", "x", 10)]
    y, a, b = [], [], []
    for ra, rb, n in cells:
        for _ in range(n):
            y.append(0.3 * (ra == "e") + 0.15 * (rb == "p") + 0.2 * (ra == "e") * (rb == "p") + rng.normal())
            a.append(ra), b.append(rb)
    out.append({"name": "synthetic-independent", "kind": "anova", "source": src, "y": y, "factors": {"rule": a, "source": b},
                "fixed": ["rule", "source"], "random": []})
    # (b) 2 x 2 within 12 blocks
    y, a, b, k = [], [], [], []
    for blk in range(12):
        u = rng.normal(0, 0.8)
        for ra in ("e", "h"):
            for rb in ("p", "x"):
                y.append(u + 0.5 * (ra == "e") + 0.1 * (rb == "p") + rng.normal())
                a.append(ra), b.append(rb), k.append(f"b{blk}")
    out.append({"name": "synthetic-block", "kind": "anova", "source": src, "y": y, "factors": {"rule": a, "source": b, "block": k},
                "fixed": ["rule", "source"], "random": ["block"]})
    # (c) mixed: phase within, group between, 10 participants
    y, ph, gr, pp = [], [], [], []
    for i in range(10):
        g = "heatmap" if i % 2 else "single"
        u = rng.normal(0, 0.7)
        for p in ("baseline", "retention"):
            y.append(u + 0.8 * (p == "retention") + rng.normal(0, 0.6))
            ph.append(p), gr.append(g), pp.append(f"P{i:02d}")
    out.append({"name": "synthetic-mixed", "kind": "anova", "source": src, "y": y, "factors": {"phase": ph, "group": gr, "participant": pp},
                "fixed": ["phase", "group"], "random": ["participant"]})
    # (d) t-tests
    base = rng.normal(0, 1, 12)
    out.append({"name": "synthetic-paired", "kind": "ttest", "type": "paired", "source": src,
                "x": list(base + 0.5 + rng.normal(0, 0.8, 12)), "y": list(base + rng.normal(0, 0.8, 12))})
    out.append({"name": "synthetic-independent-t", "kind": "ttest", "type": "independent", "source": src, "x": list(rng.normal(0.5, 1, 9)), "y": list(rng.normal(0, 1, 13))})
    out.append({"name": "synthetic-one-sample", "kind": "ttest", "type": "one-sample", "source": src, "x": list(rng.normal(72, 12, 12)), "mu": 68.0})
    return out


def nested_sets(seed: int = 20261222) -> list[dict]:
    """The experiment's paired design since 2026-12-22 (learner.analysis.bayes_anova): rule
    x source with two random effects, the demo library (source x seed, independent per
    source) and its initial points nested in it; no true source effect, a spread between
    libraries."""
    rng = np.random.default_rng(seed)
    y: list[float] = []
    f: dict[str, list[str]] = {"rule": [], "source": [], "block": [], "library": []}
    for s in range(4):
        for source in ("planner", "expert"):
            lib = rng.normal(0, 0.03)
            for p in range(6):
                pt = rng.normal(0, 0.02)
                for rule, shift in (("entropy", 0.02), ("heuristic", 0.0)):
                    y.append(0.25 + lib + pt + shift + rng.normal(0, 0.005))
                    for k, v in (("rule", rule), ("source", source), ("block", f"{source}:{s}:{p}"), ("library", f"{source}:{s}")):
                        f[k].append(v)
    return [{"name": "synthetic-nested-library", "kind": "anova", "source": f"synthetic, numpy default_rng({seed})", "y": y,
             "factors": f, "fixed": ["rule", "source"], "random": ["block", "library"]}]


def run_r(datasets: list[dict], iterations: int, methods: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.json", Path(tmp) / "out.json"
        src.write_text(json.dumps({"datasets": datasets}))
        subprocess.run(["Rscript", str(R_SCRIPT), str(src), str(dst), str(iterations), methods], check=True, timeout=3600)
        return json.loads(dst.read_text())


def ours(d: dict, iterations: int = 20000, seed: int = 0) -> dict[str, tuple[float, float]]:
    """learner.bayes on one data set: model name -> (log BF, proportional error)."""
    from learner import bayes

    if d["kind"] == "ttest":
        y = d.get("y")
        m = bayes.ttest_bf(d["x"], y, paired=d["type"] == "paired", mu=d.get("mu", 0.0))
        return {"ttest": (m.log_bf, m.error)}
    res = bayes.anova_bf(d["y"], d["factors"], d["fixed"], d["random"], iterations=iterations, seed=seed)
    return {k: (v.log_bf, v.error) for k, v in res.items()}


def brute_force(d: dict, model: str) -> float | None:
    """log BF of one model by a dense grid over log g (up to 3 g), against anovaBF's
    denominator: a deterministic value, free of Monte Carlo error. None above 3 g."""
    from learner import bayes

    def one(terms: list[str]) -> float:
        if not terms:
            return 0.0
        blocks = [bayes.term_matrix(t, d["factors"], d["random"]) for t in terms]
        rs = [bayes.R_RANDOM if any(f in d["random"] for f in t.split(":")) else bayes.R_FIXED for t in terms]
        m = bayes.LinearModel(np.asarray(d["y"]), blocks, rs)
        mode, top = m._mode()
        n = {1: 4001, 2: 801, 3: 81}[len(terms)]  # 81 per axis: within 2e-6 of 161 (tests/test_bayes_oracle.py)
        axes = [np.linspace(c - 14, c + 26, n) for c in mode]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(terms))
        vals = np.concatenate([m.log_integrand(c) for c in np.array_split(grid, max(1, len(grid) // 20000))])
        h = axes[0][1] - axes[0][0]
        return top + math.log(float(np.exp(vals - top).sum()) * h ** len(terms))

    terms = model.split(" + ")
    if len(terms) > 3:
        return None
    return one(terms) - one(list(d["random"]))


def agreement(ours_lb: float, ours_err: float, r: dict) -> float:
    """|ours - R| over the tolerance 3 sqrt(e_R^2 + e_ours^2) (+1e-6): <= 1 passes."""
    return abs(ours_lb - r["log_bf"]) / (3 * math.hypot(r["error"], ours_err) + 1e-6)


def table(fixture: dict, brute: bool = True) -> None:
    print("| data set | model | grid (exact) | ours (err) | R simple (err) | ours vs R simple | R auto (err) | R importance (err) |")
    print("|---|---|---|---|---|---|---|---|")
    for d in fixture["datasets"]:
        mine = ours(d)
        r = fixture["r"]["results"][d["name"]]
        for model, (lb, err) in mine.items():
            if d["kind"] == "ttest":
                t = r["ttest"]
                print(f"| {d['name']} ({d['type']} t) | ttestBF | - | {lb:.4f} ({err:.0e}) | {t['log_bf']:.4f} ({t['error']:.0e}) "
                      f"| {agreement(lb, err, t):.2f} | - | - |")
                continue
            g = brute_force(d, model) if brute else None
            cell = lambda m: f"{r[m][model]['log_bf']:.4f} ({r[m][model]['error']:.1e})"  # noqa: E731
            print(f"| {d['name']} | {model} | {'-' if g is None else f'{g:.4f}'} | {lb:.4f} ({err:.1e}) | {cell('simple')} "
                  f"| {agreement(lb, err, r['simple'][model]):.2f} | {cell('auto')} | {cell('importance')} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", type=Path, action="append", default=[])
    p.add_argument("--study", type=Path, action="append", default=[])
    p.add_argument("--iterations", type=int, default=100000)
    p.add_argument("--write", action="store_true", help="run R and write the fixture (a new file)")
    p.add_argument("--write-nested", action="store_true",
                   help="run R (method simple) on the nested library design and write its fixture (a new file)")
    a = p.parse_args()
    if a.write_nested:
        if NESTED.exists():
            print(f"{NESTED} exists: not overwritten", file=sys.stderr)
            return 2
        sets = nested_sets()
        NESTED.write_text(json.dumps({"datasets": sets, "r": run_r(sets, a.iterations, "simple")}, indent=1))
        print(f"wrote {NESTED}")
        return 0
    if a.write:
        sets = []
        for i, e in enumerate(a.experiment):
            sets += experiment_sets(e, f"experiment{i}")
        for i, s in enumerate(a.study):
            sets += study_sets(s, f"study{i}")
        sets += synthetic_sets()
        r = run_r(sets, a.iterations, "auto,importance,simple")
        if FIXTURE.exists():
            print(f"{FIXTURE} exists: not overwritten", file=sys.stderr)
            return 2
        FIXTURE.write_text(json.dumps({"datasets": sets, "r": r}, indent=1))
        print(f"wrote {FIXTURE}")
    table(json.loads(FIXTURE.read_text()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
