"""The determinism audit: does a re-run of a session repeat its decisions and its numbers?

A re-run (``lfdlog.rescore`` with the recorded settings) repeats the same arithmetic, but
on another CPU, BLAS kernel or thread count the floating-point operations are grouped
differently (a dot product summed in another order, a fused multiply-add or not), so
every computed float may differ at rounding level. The audit therefore splits what a
session records into:

* **decisions**, compared exactly: the demonstrations given (their samples, grid points
  and sources, copied into a re-run: a difference means other inputs), discards and
  phase changes, the demo set of each fit (``demo_ids``), the K chosen
  and the Ks tried (``n_components``, the keys of ``bic``; a ProMP's ``n_basis`` and the
  basis counts tried), the EM's iteration count and convergence, per grid point success and the collision and outside counts, the number
  of demos, every setting copied into an event (weights, formula, rule, display,
  ``reg``), the suggestion (``suggested_index``), what the display showed
  (``GuidanceShown``), and the end (``SessionEnded``: reason, demos, reached), plus the
  order and kinds of these events and the shapes of every array;
* **numbers**, compared within a tolerance: fitted priors, means, covariances, the
  log-likelihood (a ProMP's weight mean and covariance, ``noise_var``), BIC, distances to the goal, efficacy and efficiency, failure and
  entropy maps, suggested points. Two numbers agree when
  ``|a - b| <= ABS_TOL + REL_TOL * max(|a|, |b|)``.

Why ``REL_TOL = 1e-9`` and ``ABS_TOL = 1e-10``: one float64 operation rounds by at most
2**-53 (1.1e-16) relative. A re-grouped sum of n terms differs by at most about
n * 1.1e-16 of the terms' magnitudes; the fits here sum a few thousand samples (n ~ 1e3
to 1e4: up to ~1e-12) and EM repeats that up to ``max_iter`` (99) times, each step
contracting earlier differences, with covariances regularised by ``reg`` = 1e-6.
Measured between two OpenBLAS kernels (Haswell, Sandybridge), 1 and 2 threads and two
machines on the shipped sessions (``benchmarks/audit_portability.py``): BIC and
log-likelihoods ~3e-11 relative; the largest difference against its bound was a prior's,
9.2e-12, 5.6 % of the bound. The bounds leave a margin of 18x over that; a change of
input shows as a changed decision whatever the tolerance (another demo: other samples,
demo sets, fits; another weight: the weights each entropy map records). A value that is zero up to rounding (a mean at the
frame's origin, an entropy of a sure point) carries the noise of the terms it was
summed from, whose scale is the data's (positions 0.1 to 1 m, entropies 0.1 to 1 nat;
BIC and log-likelihoods, ~1e3, are never near zero): ``ABS_TOL`` is ``REL_TOL`` times
that smallest scale, 0.1. Measured: 1.2e-12 on a mean at the origin.

Digests of floats (``PolicyEvaluated.trajectories_sha256``, the sha256 of the
reproductions' float64 bytes) are equal only under bit-identical arithmetic, and a
digest over rounded values would flip whenever a value lies within the noise of a
rounding boundary (for thousands of values, almost surely): the audit does not compare
them, it compares the numbers the trajectories decide (distance to the goal, counts,
success). They are reported as equal or not, for information.

A decision taken at its threshold (a distance within the tolerance of the goal
tolerance, two entropies within the tolerance of each other) can flip under rounding
noise; the audit reports that as the decision that differs, with the numbers beside it.

``RULE`` names this rule; a new session file records it and the tolerance in its
metadata (``audit``), and the versions that computed it (``environment``, see
``lfdlog.provenance``); a file without them is audited under this module's defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .events import DERIVED_KINDS, VOLATILE_FIELDS, payload
from .tolerance import ABS_TOL, REL_TOL, RULE, Tolerance  # noqa: F401 (re-exported: the audit's rule)


# The events the audit compares: the teacher's demonstrations and phases (copied into a
# re-run, so equal unless the inputs differ), the learner's, what the display showed, the end.
AUDITED_KINDS = ("DemonstrationRecorded", "DemonstrationDiscarded", "PhaseChanged", *DERIVED_KINDS, "GuidanceShown", "SessionEnded")
# Fields computed in floating point: compared within the tolerance.
NUMBERS: dict[str, frozenset[str]] = {
    "ModelFitted": frozenset({"bic", "priors", "means", "covariances", "log_likelihood"}),
    "PrimitiveFitted": frozenset({"bic", "weight_mean", "weight_cov", "noise_var"}),
    "PolicyEvaluated": frozenset({"d_goal", "efficacy", "efficiency"}),
    "EntropyMapComputed": frozenset({"failure", "entropy"}),
    "GuidanceSuggested": frozenset({"point"}),
    "SessionEnded": frozenset({"efficacy", "efficiency"}),
}
# Fields not compared: wall times, bit-exact digests of floats (see the docstring), and
# the end's transport facts (carried from the teacher's side or counted by a live
# service, not by the learner). Every other field is a decision.
NOT_COMPARED: dict[str, frozenset[str]] = {
    "PolicyEvaluated": frozenset({"trajectories_sha256"}),
    "SessionEnded": frozenset({"missed_samples", "dropped_messages", "dropped_by_reason", "learner_failures"}),
}
REFERENCES = ("model_seq", "evaluation_seq", "entropy_seq", "suggestion_seq")
EXIT_REPRODUCED, EXIT_DECISIONS_DIFFER, EXIT_NUMBERS_DIFFER = 0, 6, 7


@dataclass
class Largest:
    """The number closest to its bound (``ratio`` = |a - b| / bound)."""

    ratio: float
    diff: float
    where: str


@dataclass
class AuditReport:
    decisions: list[str] = field(default_factory=list)  # decisions that differ, in event order
    numbers: list[str] = field(default_factory=list)  # numbers beyond the tolerance
    largest: Largest | None = None
    n_compared: int = 0
    digests_equal: tuple[int, int] = (0, 0)  # (equal, compared) trajectory digests
    tolerance: Tolerance = Tolerance()
    tolerance_source: str = "this lfdlog's default"
    environments: tuple[dict[str, Any], dict[str, Any]] = ({}, {})

    @property
    def problems(self) -> list[str]:
        return self.decisions + self.numbers

    @property
    def exit_code(self) -> int:
        return EXIT_DECISIONS_DIFFER if self.decisions else EXIT_NUMBERS_DIFFER if self.numbers else EXIT_REPRODUCED

    def verdict(self) -> str:
        """One line: what repeated, or the first decision that differs."""
        if self.decisions:
            more = f" (and {len(self.problems) - 1} more differences)" if len(self.problems) > 1 else ""
            return f"decisions differ: first {self.decisions[0]}{more}"
        if self.numbers:
            more = f" (and {len(self.numbers) - 1} more)" if len(self.numbers) > 1 else ""
            return f"decisions identical; numbers beyond tolerance: first {self.numbers[0]}{more}"
        big = (f"largest difference {self.largest.diff:.2g} in {self.largest.where}" + (
               f", {100 * self.largest.ratio:.2g} % of its bound" if math.isfinite(self.largest.ratio) else "")
               if self.largest and self.largest.diff > 0
               else "every number equal")
        return f"decisions identical; numbers within tolerance ({big})"

    def lines(self) -> list[str]:
        t = self.tolerance
        out = [self.verdict(), f"  {self.n_compared} events compared; tolerance rel {t.rel:g}, abs {t.abs:g} ({self.tolerance_source})"]
        equal, n = self.digests_equal
        if n:
            out.append(f"  trajectory digests (bit-exact, not audited): {equal} of {n} equal")
        a, b = self.environments
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                out.append(f"  {key}: original {a.get(key, 'not recorded')}, re-run {b.get(key, 'not recorded')}")
        return out


def _rows(path: str | Path) -> tuple[list[tuple[int, dict[str, Any]]], dict[str, str]]:
    """(original seq, payload) of each audited event, cross-references as positions."""
    from .store.reader import SessionReader

    reader = SessionReader(path, warn=False)
    rows = []
    # Cross-references are seqs within each file; signatures (one file may be signed,
    # the other not) shift seqs, so they are compared as positions among the rest.
    position: dict[int, int] = {}
    for e in reader.events():
        if e.kind == "ChainSigned":
            continue
        position[e.seq] = len(position)
        if e.kind not in AUDITED_KINDS:
            continue
        p = payload(e)
        for f in VOLATILE_FIELDS | NOT_COMPARED.get(e.kind, frozenset()) - {"trajectories_sha256"}:
            p.pop(f, None)  # the digest is kept to be counted (not audited)
        for ref in REFERENCES:
            if p.get(ref) is not None:
                p[ref] = position.get(p[ref], -1)
        rows.append((e.seq, p))
    return rows, reader.metadata


Difference = tuple[bool, str, str]  # (a decision?, where within the field: "[i]['k']", what)


def _first_difference(a: Any, b: Any, path: str = "") -> tuple[str, str] | None:
    """Where two JSON values first differ exactly (``[i]`` / ``['key']`` path) and how, or None."""
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return path, f" has {len(a)} entries in the original, {len(b)} in the re-run"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, dict) and isinstance(b, dict) and set(a) == set(b):
        for k in sorted(a):
            d = _first_difference(a[k], b[k], f"{path}[{k!r}]")
            if d:
                return d
        return None
    if a == b and (type(a) is type(b) or (_is_number(a) and _is_number(b))):
        return None
    return path, f": {a!r} in the original, {b!r} in the re-run"


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numbers(a: Any, b: Any, tol: Tolerance, path: str, worst: list[Any]) -> Difference | None:
    """Compare two number arrays (nested lists or dicts) within ``tol``: the first
    structural difference (a decision: shapes, keys, None), else the first number beyond
    the bound; ``worst`` keeps the number closest to its bound."""
    if isinstance(a, list) and isinstance(b, list) or isinstance(a, dict) and isinstance(b, dict):
        if isinstance(a, dict) and set(a) != set(b):
            return True, path, f" has keys {sorted(a)} in the original, {sorted(b)} in the re-run"
        if len(a) != len(b):
            return True, path, f" has {len(a)} entries in the original, {len(b)} in the re-run"
        keys = list(range(len(a))) if isinstance(a, list) else sorted(a)
        found = None
        for k in keys:
            d = _numbers(a[k], b[k], tol, f"{path}[{k!r}]", worst)
            if d and d[0]:
                return d
            found = found or d
        return found
    if _is_number(a) and _is_number(b):
        diff, bound = abs(float(a) - float(b)), tol.bound(float(a), float(b))
        ratio = diff / bound if bound > 0 else math.inf if diff > 0 else 0.0
        if math.isfinite(diff) and ratio > worst[0]:
            worst[:] = [ratio, diff, path]
        if not diff <= bound:
            return False, path, f": {a!r} in the original, {b!r} in the re-run (difference {diff:.3g} > {bound:.3g})"
        return None
    d = _first_difference(a, b, path)
    return None if d is None else (True, *d)


def compare(original: str | Path, rerun: str | Path, tolerance: Tolerance | None = None) -> AuditReport:
    """Audit ``rerun`` against ``original`` (see the module docstring). The tolerance
    is ``tolerance``, else the one the original records, else the defaults."""
    from .provenance import recorded_environment

    a, meta_a = _rows(original)
    b, meta_b = _rows(rerun)
    recorded = Tolerance.recorded(meta_a)
    tol = tolerance or recorded or Tolerance()
    report = AuditReport(tolerance=tol, environments=(recorded_environment(meta_a), recorded_environment(meta_b)),
                         tolerance_source="given" if tolerance else "recorded in the original" if recorded else
                         "this lfdlog's default: the original records none")
    worst: list[Any] = [0.0, 0.0, ""]
    digests = [0, 0]
    for i, ((seq, x), (_, y)) in enumerate(zip(a, b)):
        kind = x["kind"]
        if y["kind"] != kind:
            report.decisions.append(f"event {i} of the audited ({kind} at seq {seq}): a {y['kind']} in the re-run")
            break
        report.n_compared += 1
        if "trajectories_sha256" in x:
            digests[0] += x.pop("trajectories_sha256") == y.pop("trajectories_sha256", None)
            digests[1] += 1
        numbers = NUMBERS.get(kind, frozenset())
        for name in sorted(set(x) | set(y)):
            if name in numbers:
                local: list[Any] = [0.0, 0.0, ""]
                d = _numbers(x.get(name), y.get(name), tol, "", local)
                if local[1] > 0 and local[0] > worst[0]:
                    worst[:] = [local[0], local[1], f"{kind}.{name}{local[2]} at seq {seq}"]
            else:
                exact = _first_difference(x.get(name), y.get(name))
                d = None if exact is None else (True, *exact)
            if d:
                (report.decisions if d[0] else report.numbers).append(f"{kind}.{name}{d[1]} at seq {seq}{d[2]}")
    if len(a) != len(b):
        report.decisions.append(f"{len(a)} audited events in the original, {len(b)} in the re-run")
    if worst[1] > 0:
        report.largest = Largest(worst[0], worst[1], worst[2])
    report.digests_equal = (digests[0], digests[1])
    return report
