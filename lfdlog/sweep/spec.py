"""A sweep's spec (TOML): its kind, its axes and their values, validated naming every problem.

Two kinds::

    kind = "experiment"          # experiment trials: tasks x rules x sources x seeds x ...
    points = 8                   # initial points spread over each task's grid, or "all"
    max_demos = 3                # or an axis
    [axes]
    task = ["maze", "tiny.toml"] # built-in names or task files (relative to the spec)
    rule = ["entropy", "heuristic"]
    source = ["planner", "expert"]
    seed = [0, 1]
    weights = [[1, 1, 1], [1, 2, 1]]
    formula = ["monotone"]
    normalisation = ["task"]
    k_range = [[1, 3]]
    k_grow = [0]
    reg = [1e-6]

    kind = "rescore"             # every session of a study folder x re-scoring settings
    study = "../studies/sim24"   # relative to the spec
    phases = ["training"]        # optional: only these phases' sessions
    write_sessions = false       # true: keep each re-scored session as a new MCAP file
    [axes]
    weights = [[1, 1, 1], [1, 4, 1]]
    formula = ["monotone", "paper"]

An axis left out takes one value: the learner's default for an experiment, the
session's own setting for a re-scoring (a null in the results). ``parse_spec`` returns
a ``SweepSpec`` or raises ``InvalidInputError`` listing every problem (unknown key or
axis, bad or duplicate value, two spellings of one value (a task file named twice, a
built-in task and its file, a rule and its default reading, proportional weights),
empty axis, too many cells). Expanding it into cells
needs the inputs (``lfdlog.sweep.cells``).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learner.demos import MAX_SEED, SOURCES
from learner.entropy import FORMULAS, MAX_WEIGHT, NORMALISATIONS
from learner.guidance import RULES
from learner.assessment import RULE_VARIANTS
from learner.settings import AT_CAP, FAMILIES, SEARCHES, LearnerSettings
from learner.tpgmm import REPRODUCTIONS

from ..errors import InvalidInputError
from ..inputs import MAX_SPEC_BYTES, read_text_bounded

KINDS = ("experiment", "rescore")
MAX_CELLS = 2_000_000  # far beyond a study-scale sweep; a typo (an axis of 10^6 seeds) is refused before any work
MAX_AXIS_VALUES = 10_000
_DEFAULT = LearnerSettings()

# The learner's fit and reproduction options (LearnerSettings): a warm vs scratch or a
# reproduction comparison is paired on the same cells but for that axis.
LEARNER_OPTION_AXES = ("search", "warm_at_cap", "reproduction", "bandwidth_scale", "family")
EXPERIMENT_AXES = ("task", "rule", "source", "seed", "weights", "formula", "normalisation", "k_range", "k_grow", "reg", "max_demos",
                   *LEARNER_OPTION_AXES)
RESCORE_AXES = ("weights", "formula", "normalisation", "rule", "k_range", "k_grow", "reg", "family")
TOP_KEYS = {
    "experiment": {"kind", "description", "points", "max_demos", "axes"},
    "rescore": {"kind", "description", "study", "phases", "write_sessions", "axes"},
}
EXPERIMENT_DEFAULTS: dict[str, Any] = {
    "rule": ["entropy"], "source": ["planner"], "seed": [0], "weights": [[1.0, 1.0, 1.0]], "formula": ["monotone"],
    "normalisation": ["task"], "k_range": [list(_DEFAULT.k_range)], "k_grow": [_DEFAULT.k_grow], "reg": [_DEFAULT.reg],
    **{axis: [getattr(_DEFAULT, axis)] for axis in LEARNER_OPTION_AXES},
}
PHASES = ("baseline", "training", "retention", "transfer")


@dataclass(frozen=True)
class SweepSpec:
    """A validated spec: ``axes`` maps each axis of the kind to its values (JSON-ready:
    lists, numbers, strings; None for "as recorded" in a re-scoring)."""

    kind: str
    axes: dict[str, list[Any]]
    base: Path  # the spec's folder: relative paths are read from here
    points: int | None = None  # experiment: initial points per task (None: all)
    study: Path | None = None
    phases: tuple[str, ...] = ()
    write_sessions: bool = False
    description: str = ""
    source: str = field(default="spec", compare=False)

    def canonical(self) -> str:
        """The spec as canonical JSON (what a re-run into the same folder must match)."""
        return json.dumps(
            {"kind": self.kind, "axes": self.axes, "points": self.points, "study": str(self.study) if self.study else None,
             "phases": list(self.phases), "write_sessions": self.write_sessions},
            sort_keys=True, separators=(",", ":"),
        )

    def n_settings(self) -> int:
        return math.prod(len(v) for v in self.axes.values())


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_value(axis: str, v: Any, base: Path) -> str | None:
    """Why ``v`` is not a value of ``axis`` (None: it is)."""
    if axis == "task":
        if not isinstance(v, str) or not v:
            return f"{v!r} is not a task name or file"
        from learner.tasks import TASKS

        if v not in TASKS and not (base / v).is_file():
            return f"unknown task {v!r}: not a built-in task ({', '.join(TASKS)}) nor a file beside the spec"
        return None
    if axis == "rule":
        allowed = RULES + tuple(RULE_VARIANTS)
        return None if v in allowed else f"unknown rule {v!r}: choose from {', '.join(allowed)}"
    if axis == "source":
        return None if v in SOURCES else f"unknown demo source {v!r}: choose from {', '.join(SOURCES)}"
    if axis == "formula":
        return None if v in FORMULAS else f"unknown entropy formula {v!r}: choose from {', '.join(FORMULAS)}"
    if axis == "normalisation":
        return None if v in NORMALISATIONS else f"unknown normalisation {v!r}: choose from {', '.join(NORMALISATIONS)}"
    if axis == "seed":
        ok = isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_SEED
        return None if ok else f"a seed is a whole number 0..{MAX_SEED}, got {v!r}"
    if axis in ("k_grow", "max_demos"):
        lo = 0 if axis == "k_grow" else 1
        hi = _DEFAULT.k_cap if axis == "k_grow" else 1000
        ok = isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi
        return None if ok else f"expected a whole number {lo}..{hi}, got {v!r}"
    if axis == "reg":
        return None if _finite(v) and 0 < v <= 1 else f"expected a finite number of m^2 in (0, 1], got {v!r}"
    if axis in ("search", "warm_at_cap", "reproduction", "family"):
        allowed = {"search": SEARCHES, "warm_at_cap": AT_CAP, "reproduction": REPRODUCTIONS, "family": FAMILIES}[axis]
        return None if v in allowed else f"unknown {axis} {v!r}: choose from {', '.join(allowed)}"
    if axis == "bandwidth_scale":
        return None if _finite(v) and 0.001 <= v <= 1000 else f"expected a number of grid spacings in 0.001..1000, got {v!r}"
    if axis == "k_range":
        ok = (isinstance(v, list) and len(v) == 2 and all(isinstance(k, int) and not isinstance(k, bool) for k in v)
              and 1 <= v[0] <= v[1] <= _DEFAULT.k_cap)
        return None if ok else f"expected [first, last] with 1 <= first <= last <= {_DEFAULT.k_cap}, got {v!r}"
    if axis == "weights":
        if not (isinstance(v, list) and len(v) == 3 and all(_finite(w) for w in v)):
            return f"expected three finite numbers [alpha, beta, gamma], got {v!r}"
        if any(w < 0 or w > MAX_WEIGHT for w in v) or sum(v) == 0:
            return f"weights must be in 0..{MAX_WEIGHT:g} and not all zero, got {v!r}"
        return None
    raise AssertionError(axis)  # pragma: no cover - axes are checked before values


def _identities(axis: str, v: Any, base: Path, kind: str = "experiment") -> list[tuple[Any, str]]:
    """What ``v`` resolves to, as (key, what two values with that key are), most
    specific first: two spellings of one value make the same cells twice."""
    if axis == "task":
        from learner.tasks import TASKS

        from ..task_files import task_by_name

        out: list[tuple[Any, str]] = []
        if v not in TASKS:
            out.append((("file", str((base / v).resolve())), f"the same task file ({(base / v).resolve()})"))
        task = task_by_name(v if v in TASKS else str(base / v))  # InvalidInputError: said by the caller
        # A renamed or re-described copy is the same task: its cells would be computed twice.
        content = json.dumps(task.model_dump(mode="json", exclude={"name", "description"}), sort_keys=True, separators=(",", ":"))
        return out + [(("content", content), f"the same task (equal content but for its name or description; named {task.name!r})")]
    if axis == "rule":
        from learner.assessment import rule_settings
        from learner.settings import GuidanceSettings

        if kind == "rescore" and v in ("heuristic", "lookahead"):
            return []  # a bare rule keeps the session's own reading: not the default one
        g = rule_settings(v, GuidanceSettings())
        reading = {"heuristic": f", reading {g.heuristic}", "lookahead": f", proxy {g.proxy}"}.get(g.rule, "")
        return [((g.rule, g.heuristic if g.rule == "heuristic" else "", g.proxy if g.rule == "lookahead" else ""),
                 f"one rule ({g.rule}{reading})")]
    if axis == "weights":  # eq. 2 divides by the weights' sum: only their ratios matter
        s = sum(v)
        return [(tuple(round(w / s, 12) for w in v), "one weighting (only the ratios of the weights matter: eq. 2 divides by their sum)")]
    return []


def _same_values(axis: str, spellings: list[str], base: Path, kind: str = "experiment") -> list[str]:
    """Problems: pairs of distinct values of ``axis`` (JSON spellings) that resolve to
    one value (a task file named twice, a built-in task and its file, a rule and its
    default reading, proportional weights)."""
    problems = []
    seen: dict[Any, str] = {}
    for k in spellings:
        v = json.loads(k)
        try:
            identities = _identities(axis, v, base, kind)
        except (InvalidInputError, ValueError, OSError) as exc:
            problems.append(f"{v!r}: {exc}")
            continue
        for key, what in identities:
            if key in seen:
                problems.append(f"{seen[key]} and {k} are {what}: give it once")
                break
        else:
            for key, _ in identities:
                seen[key] = k
    return problems


def _normal(axis: str, v: Any) -> Any:
    if axis == "weights":
        return [float(w) for w in v]
    if axis in ("reg", "bandwidth_scale"):
        return float(v)
    return v


def parse_spec(text: str, base: str | Path = ".", source: str = "spec") -> SweepSpec:
    """Validate a spec's TOML text; relative paths are read from ``base``."""
    base = Path(base)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{source}: not valid TOML: {exc}") from None
    problems: list[str] = []
    kind = data.get("kind")
    if kind not in KINDS:
        raise InvalidInputError(f"{source}: 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
    for key in sorted(set(data) - TOP_KEYS[kind]):
        problems.append(f"unknown key {key!r} (a spec of kind {kind} has {', '.join(sorted(TOP_KEYS[kind]))})")
    names = EXPERIMENT_AXES if kind == "experiment" else RESCORE_AXES
    raw = data.get("axes", {})
    if not isinstance(raw, dict):
        problems.append("'axes' must be a table of axis = [values]")
        raw = {}
    axes: dict[str, list[Any]] = {}
    for axis, values in raw.items():
        if axis not in names:
            problems.append(f"unknown axis {axis!r} (a sweep of kind {kind} has {', '.join(names)})")
            continue
        if not isinstance(values, list):
            problems.append(f"axes.{axis}: expected a list of values, got {values!r}")
            continue
        if not values:
            problems.append(f"axes.{axis} is empty: give at least one value or leave the axis out")
            continue
        if len(values) > MAX_AXIS_VALUES:
            problems.append(f"axes.{axis} has {len(values)} values, at most {MAX_AXIS_VALUES}")
            continue
        good = []
        for v in values:
            why = _check_value(axis, v, base)
            if why:
                problems.append(f"axes.{axis}: {why}")
            else:
                good.append(_normal(axis, v))
        keys = [json.dumps(v) for v in good]
        for k in sorted({k for k in keys if keys.count(k) > 1}):
            problems.append(f"axes.{axis}: {k} is given {keys.count(k)} times")
        problems.extend(f"axes.{axis}: {why}" for why in _same_values(axis, list(dict.fromkeys(keys)), base, kind))
        axes[axis] = good
    points: int | None = None
    study: Path | None = None
    phases: tuple[str, ...] = ()
    write = False
    if kind == "experiment":
        if "task" not in raw:
            problems.append("axes.task is missing: name at least one task")
        p = data.get("points", "all")
        if p == "all":
            points = None
        elif isinstance(p, int) and not isinstance(p, bool) and p >= 1:
            points = p
        else:
            problems.append(f"points must be a whole number >= 1 or \"all\", got {p!r}")
        if "max_demos" in data:
            if "max_demos" in raw:
                problems.append("max_demos is given both as a key and as an axis: give it once")
            else:
                why = _check_value("max_demos", data["max_demos"], base)
                problems.extend([f"max_demos: {why}"] if why else [])
                axes["max_demos"] = [data["max_demos"]]
        for axis in names:
            if axis not in axes and axis not in raw:
                axes[axis] = list(EXPERIMENT_DEFAULTS.get(axis, [20]))
        # An option that only acts with another's value: crossed with the others it repeats cells.
        for axis, needs, value in (("bandwidth_scale", "reproduction", "situation"), ("warm_at_cap", "search", "warm"),
                                   *((a, "family", "tpgmm") for a in ("search", "warm_at_cap", "reproduction", "bandwidth_scale",
                                                                      "k_range", "k_grow"))):
            others = [v for v in axes.get(needs, []) if v != value]
            if len(axes.get(axis, [])) > 1 and others:
                problems.append(f"axes.{axis}: it acts only with {needs} {value!r}; crossed with {needs} {others[0]!r} its "
                                f"values would compute the same cells: sweep {axis} in a spec whose {needs} axis is [{value!r}]")
    else:
        s = data.get("study")
        if not isinstance(s, str) or not s:
            problems.append("study must name a study folder (relative to the spec)")
        else:
            study = (base / s).resolve()
            if not (study / "plan.toml").is_file() or not (study / "sessions").is_dir():
                problems.append(f"study {s!r}: {study} is not a study folder (plan.toml and sessions/)")
        ph = data.get("phases", list(PHASES))
        if not isinstance(ph, list) or not ph or any(x not in PHASES for x in ph):
            problems.append(f"phases must be a non-empty list of {', '.join(PHASES)}, got {ph!r}")
        else:
            phases = tuple(dict.fromkeys(ph))
        w = data.get("write_sessions", False)
        if not isinstance(w, bool):
            problems.append(f"write_sessions must be true or false, got {w!r}")
        write = bool(w) if isinstance(w, bool) else False
        for axis in names:
            if axis not in raw:
                axes[axis] = [None]  # as recorded
        # A TP-GMM option crossed with a ProMP re-scoring repeats its cells (a ProMP reads none of them).
        for axis in ("k_range", "k_grow"):
            if len(axes.get(axis, [])) > 1 and "promp" in axes.get("family", []):
                problems.append(f"axes.{axis}: it acts only with family 'tpgmm'; crossed with family 'promp' its values would "
                                f"compute the same cells: sweep {axis} in a spec whose family axis is ['tpgmm'] (or left out)")
        for v in axes.get("rule", []):
            if v is not None and v not in RULES:
                problems.append(f"axes.rule: a re-scoring takes a rule name ({', '.join(RULES)}), got {v!r}")
    if not isinstance(data.get("description", ""), str):
        problems.append("description must be text")
    axes = {a: axes[a] for a in names if a in axes}
    n = math.prod(len(v) for v in axes.values()) if axes else 0
    if n > MAX_CELLS:
        problems.append(f"the axes make {n} settings, more than {MAX_CELLS}: split the sweep")
    if problems:
        raise InvalidInputError(f"{source}: {len(problems)} problem{'s' if len(problems) > 1 else ''}: " + "; ".join(problems))
    return SweepSpec(kind, axes, base.resolve(), points, study, phases, write, str(data.get("description", "")), source)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file."""
    path = Path(path)
    text = read_text_bounded(path, MAX_SPEC_BYTES, "sweep spec")
    return parse_spec(text, path.parent, str(path))
