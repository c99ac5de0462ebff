"""learner.bayes against R's BayesFactor (the oracle), pingouin, and brute-force quadrature.

The fixture tests/data/bayesfactor_oracle.json holds data sets (rows of real
``lfdlog experiment`` and ``lfdlog study`` runs, and seeded synthetic ones per design)
with R's anovaBF / ttestBF results and their reported errors; it was made by
``benchmarks/bayesfactor_oracle.py --write`` (R script: tests/bayesfactor_oracle.R).
Agreement: |log BF_ours - log BF_R| <= 3 sqrt(e_R^2 + e_ours^2) + 1e-6, e the proportional
(~ log-scale) errors each reports: three standard errors of the difference of two
independent estimates; the 1e-6 for quadrature results (both errors ~1e-10).

Which of R's estimates: BayesFactor's plain Monte Carlo from the prior (``method =
"simple"``). Its default ("auto") and its importance sampler are recorded too, but a
deterministic grid over log g (``benchmarks/bayesfactor_oracle.py`` prints it beside
every model of up to 3 g) shows that they miss the value by up to 5 of their own reported
errors (e.g. anovaBF's "auto" 0.045 low on the full independent 2 x 2 of two data sets,
at 100000 iterations), while "simple" and ours stay within 3 of theirs: their errors
understate, so they cannot be held to them. See /work/notes/issue-19.md.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from learner import bayes

HERE = Path(__file__).parent
FIXTURE = json.loads((HERE / "data" / "bayesfactor_oracle.json").read_text())
# The experiment's nested library design (2026-12-22; benchmarks/bayesfactor_oracle.py --write-nested):
# its own file, R's "simple" estimates at 50000 iterations.
NESTED = json.loads((HERE / "data" / "bayesfactor_oracle_nested.json").read_text())
SETS = {d["name"]: d for d in FIXTURE["datasets"] + NESTED["datasets"]}
R_RESULTS = {**FIXTURE["r"]["results"], **NESTED["r"]["results"]}


def ours(d: dict, iterations: int = 20000) -> dict[str, bayes.Marginal]:
    if d["kind"] == "ttest":
        return {"ttest": bayes.ttest_bf(d["x"], d.get("y"), paired=d["type"] == "paired", mu=d.get("mu", 0.0))}
    return bayes.anova_bf(d["y"], d["factors"], d["fixed"], d["random"], iterations=iterations)


def assert_agrees(name: str, mine: dict[str, bayes.Marginal], theirs: dict[str, dict]) -> None:
    assert set(mine) == set(theirs), (name, sorted(mine), sorted(theirs))
    for model, m in mine.items():
        r = theirs[model]
        tol = 3 * math.hypot(r["error"], m.error) + 1e-6
        assert abs(m.log_bf - r["log_bf"]) <= tol, (name, model, m.log_bf, r["log_bf"], tol)


@pytest.mark.parametrize("name", sorted(SETS))
def test_agrees_with_recorded_bayesfactor(name: str) -> None:
    d = SETS[name]
    r = R_RESULTS[name]
    mine = ours(d)
    if d["kind"] == "ttest":
        assert_agrees(name, mine, {"ttest": r["ttest"]})
    else:
        assert_agrees(f"{name}/simple", mine, r["simple"])


def _bayesfactor_available() -> str | None:
    if shutil.which("Rscript") is None:
        return "Rscript not installed (apt-get install r-cran-bayesfactor)"
    probe = subprocess.run(["Rscript", "-e", "suppressMessages(library(BayesFactor)); library(jsonlite)"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        return f"R's BayesFactor or jsonlite missing: {probe.stderr.strip()[:200]}"
    return None


def test_agrees_with_bayesfactor_run_now(tmp_path: Path) -> None:
    why = _bayesfactor_available()
    if why:
        pytest.skip(why)
    names = ["synthetic-block", "synthetic-mixed", "synthetic-paired", "synthetic-independent-t"]
    src = tmp_path / "in.json"
    src.write_text(json.dumps({"datasets": [SETS[n] for n in names]}))
    out = tmp_path / "out.json"
    subprocess.run(["Rscript", str(HERE / "bayesfactor_oracle.R"), str(src), str(out), "10000", "simple"],
                   check=True, timeout=600, capture_output=True)
    got = json.loads(out.read_text())["results"]
    for n in names:
        r = got[n]
        assert_agrees(n, ours(SETS[n]), r["simple"] if SETS[n]["kind"] == "anova" else {"ttest": r["ttest"]})


@pytest.mark.parametrize("kind", ["paired", "independent", "one-sample"])
def test_ttest_agrees_with_pingouin(kind: str) -> None:
    import pingouin as pg
    from scipy import stats

    rng = np.random.default_rng(5)
    for n in (5, 12, 40):
        x, y = rng.normal(0.3, 1, n), rng.normal(0, 1, n + (3 if kind == "independent" else 0))
        if kind == "paired":
            t, nx, ny = stats.ttest_rel(x, y).statistic, n, n
            m = bayes.ttest_bf(x, y, paired=True)
        elif kind == "independent":
            t, nx, ny = stats.ttest_ind(x, y).statistic, n, n + 3
            m = bayes.ttest_bf(x, y)
        else:
            t, nx, ny = stats.ttest_1samp(x, 0.0).statistic, n, None
            m = bayes.ttest_bf(x)
        ref = float(pg.bayesfactor_ttest(float(t), nx, ny, paired=kind == "paired"))
        # pingouin integrates over g with quad's default (absolute) tolerances: ~1e-4 on the log.
        assert math.log(ref) == pytest.approx(m.log_bf, abs=1e-3), (kind, n)


def test_importance_sampling_agrees_with_brute_force_quadrature() -> None:
    # Three g (the full 2 x 2 of independent groups): a dense grid over log g is a second,
    # sampling-free route to the same integral.
    d = SETS["synthetic-independent"]
    blocks = [bayes.term_matrix(t, d["factors"], []) for t in ("rule", "source", "rule:source")]
    model = bayes.LinearModel(np.asarray(d["y"]), blocks, [0.5, 0.5, 0.5])
    m = model.marginal(20000, seed=3)
    mode, top = model._mode()
    axes = [np.linspace(c - 14, c + 26, 81) for c in mode]  # 81 points agree with 161 within 2e-6
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    vals = np.concatenate([model.log_integrand(c) for c in np.array_split(grid, 27)])
    h = axes[0][1] - axes[0][0]
    brute = top + math.log(np.exp(vals - top).sum() * h**3)
    assert m.method == "importance" and m.error < 0.02
    assert abs(m.log_bf - brute) <= 3 * m.error, (m.log_bf, brute, m.error)


def test_coding_is_bayesfactors() -> None:
    # Two levels: +-1/sqrt(2); three: orthonormal and summing to zero over the levels.
    two = bayes.factor_matrix(["a", "b", "a"], random=False)
    assert np.allclose(np.abs(two), 1 / math.sqrt(2)) and two[0, 0] == -two[1, 0]
    q = bayes.factor_matrix(["a", "b", "c"], random=False)
    assert np.allclose(q.T @ q, np.eye(2)) and np.allclose(q.sum(axis=0), 0)
    assert np.array_equal(bayes.factor_matrix(["a", "b", "a"], random=True), [[1, 0], [0, 1], [1, 0]])


def test_a_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="no variance"):
        bayes.anova_bf([1.0, 1.0, 1.0, 1.0], {"a": ["x", "y", "x", "y"]}, ["a"])
    with pytest.raises(ValueError, match="2 levels"):
        bayes.anova_bf([1.0, 2.0, 3.0], {"a": ["x", "x", "x"]}, ["a"])
