"""Simulated participants: SIMULATIONS to exercise the study pipeline and its analysis
before a real study. They are not data and every output that shows them says so.

A simulated participant (seeded by the study seed and its id) has
* a baseline strategy, with the shares the paper's interviews report (IV-D): ``grid``
  (19 of 24: a lattice over the start zone, corners and intermediate points, 6-9
  demos), ``dense_random`` (2 of 24: many random points, 15-23 demos) and
  ``corners_diagonals`` (the rest: corners, then points along the diagonals, 5-7);
* a belief of how many demonstrations are needed (``Belief.n``) and a strategy shift
  (``Belief.shift``, 0-1: the chance of using "corners then diagonals");
* a learning model, one of ``MODELS`` (the plan's ``simulated_model``):

  - ``outcome_feedback`` (the default): the teacher learns from what it sees in every
    phase, the outcome map after each demo (``SessionState.efficacy_curve``). After each
    session the belief moves toward the number of demos at which the map first met the
    stop rule, ``n <- n + rate (n_seen - n)`` (``n_seen`` = that count, or, when the map
    never met it, two more than the session gave), and, when it was met,
    ``shift <- shift + rate * min(1, 2 corner_share) * (1 - shift)`` over the demos up to
    that point. The same rule runs in every phase and every group. Guidance enters only
    in training, and only through where the demos go: before each demo after the first
    the teacher follows the shown suggestion with probability ``guidance_gain`` (0-1, the
    plan's), else it places its own next point; every training session (guided or the
    control display ``none``) stops when the map meets the stop rule or at
    ``max_demos``. With ``guidance_gain = 0`` a guided teacher does exactly what a
    control teacher does (the same draws), so guidance is worth nothing beyond practice.
    The default 0.5 was chosen before any run of this model, as the midpoint (half of the
    suggestions followed); it is not from the paper.
  - ``guided_drift`` (the model before issue 19, kept for ``studies/sim24.toml``): after
    each *guided* training trial only, ``n <- n + rate (n_trial - n)`` and
    ``shift <- shift + rate * min(1, 2 corner_share) * (1 - shift)``, where
    ``corner_share`` is the share of the trial's demos near a corner of the grid (the
    guided points). Nothing is learnt outside guided training, so efficiency must rise
    whatever guidance does: the training effect is built in;
* a demo quality: the expert teacher's style (``QUALITY``: steady, human, shaky);
* a pace: seconds of thought between demos (less when a suggestion is shown);
* simulated questionnaire answers: NASA-TLX around a personal load level (effort and,
  in the heatmap group, frustration lower after training; perceived performance
  worse, as the paper saw), SUS around 75 (heatmap) or 63 (single point), and
  interview notes that say they are simulated.
In training, a ``single``-display participant demonstrates at the shown point; a
``heatmap`` participant picks among the three highest-entropy points it sees.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np

from learner.demos import EXPERT_STYLES, ExpertStyle

from .questionnaires import SUS_ITEMS, TLX_SUBSCALES

STRATEGIES = ("grid", "dense_random", "corners_diagonals")
QUALITY: dict[str, ExpertStyle] = {
    "steady": EXPERT_STYLES["steady"],
    "human": EXPERT_STYLES["human"],
    "shaky": replace(EXPERT_STYLES["human"], jitter=0.015, lag=0.3, route_spread=0.02),
}
SIMULATION_LABEL = "SIMULATED participant (a model, not data)"
MODELS = ("outcome_feedback", "guided_drift")
DEFAULT_GUIDANCE_GAIN = 0.5  # chosen before any run: the midpoint, half of the suggestions followed
MODEL_ASSUMPTIONS = {
    "outcome_feedback": ("the simulated teachers learn from the outcome map they see after each demo, in every phase and "
                         "group (toward the demo count at which the map first met the stop rule, and toward corners when "
                         "that worked); guidance acts only in training, where a teacher follows each suggestion with "
                         "probability guidance_gain = {gain:g} (0: guidance is worth nothing beyond practice)"),
    "guided_drift": ("the simulated teachers learn only from guided training trials (their demo count moves toward the "
                     "trial's and their strategy toward corners), so efficiency rises whatever guidance does: the training "
                     "effect is built into this model (guidance_gain is not used)"),
}


def assumptions(model: str, gain: float) -> str:
    """What the simulation assumes, in one sentence (the report's first lines)."""
    return MODEL_ASSUMPTIONS[model].format(gain=gain)


@dataclass(frozen=True)
class Belief:
    """What a participant thinks teaching needs: ``n`` demos, ``shift`` (0-1) the chance
    of the "corners then diagonals" strategy instead of their baseline one."""

    n: float
    shift: float


@dataclass(frozen=True)
class SimulatedParticipant:
    id: str
    group: str
    display: str  # "heatmap" | "single" | "none" (a control group: training without guidance)
    seed: int
    strategy: str  # baseline strategy, one of STRATEGIES
    belief: Belief  # before training
    learning_rate: float  # 0-1
    quality: str  # key of QUALITY
    think_s: float  # mean seconds between unguided demos
    load: float  # personal NASA-TLX level (0-100)
    sus_target: float  # personal SUS level (0-100)


def _rng(*keys: int | str) -> np.random.Generator:
    return np.random.default_rng([k if isinstance(k, int) else zlib.crc32(k.encode()) for k in keys])


def make_participant(pid: str, group: str, display: str, study_seed: int, qualities: tuple[str, ...]) -> SimulatedParticipant:
    """The simulated participant ``pid`` (the same id and seed give the same one)."""
    rng = _rng(study_seed, pid, "participant")
    u = rng.uniform()
    strategy = "grid" if u < 19 / 24 else "dense_random" if u < 21 / 24 else "corners_diagonals"
    n = {"grid": rng.integers(6, 10), "dense_random": rng.integers(15, 24), "corners_diagonals": rng.integers(5, 8)}[strategy]
    shift = 0.3 if strategy == "corners_diagonals" else 0.0
    return SimulatedParticipant(
        id=pid, group=group, display=display, seed=study_seed, strategy=strategy, belief=Belief(float(n), shift),
        learning_rate=float(rng.uniform(0.35, 0.8)), quality=qualities[int(rng.integers(len(qualities)))],
        think_s=float(rng.uniform(8.0, 20.0)), load=float(np.clip(rng.normal(45.0, 12.0), 10, 90)),
        sus_target=float(np.clip(rng.normal(75.0 if display == "heatmap" else 63.0, 12.0), 20, 100)),
    )


# ---------------------------------------------------------------- where demos go

def corners_diagonals(rows: int, cols: int, n: int) -> list[int]:
    """The four corners, then points along both diagonals (outside in), up to ``n``."""
    cells = [(0, 0), (rows - 1, cols - 1), (0, cols - 1), (rows - 1, 0)]
    for f in (1 / 3, 2 / 3, 1 / 2, 1 / 6, 5 / 6):
        r = round(f * (rows - 1))
        cells += [(r, round(f * (cols - 1))), (r, round((1 - f) * (cols - 1)))]
    return _unique([r * cols + c for r, c in cells])[:n]


def grid_cover(rows: int, cols: int, n: int) -> list[int]:
    """A lattice of about ``n`` points over the zone, corners included, row by row."""
    a = 2 if n < 9 or rows < 3 else 3
    b = max(2, int(np.ceil(n / a)))
    rs = np.round(np.linspace(0, rows - 1, a)).astype(int)
    cs = np.round(np.linspace(0, cols - 1, min(b, cols))).astype(int)
    return _unique([int(r * cols + c) for r in rs for c in cs])[:n]


def dense_random(rows: int, cols: int, n: int, rng: np.random.Generator) -> list[int]:
    return [int(i) for i in rng.choice(rows * cols, size=min(n, rows * cols), replace=False)]


def _unique(xs: list[int]) -> list[int]:
    return list(dict.fromkeys(xs))


def unguided_points(p: SimulatedParticipant, belief: Belief, shape: tuple[int, int], rng: np.random.Generator) -> list[int]:
    """The grid indices the participant demonstrates at, in order, when no guidance is shown."""
    rows, cols = shape
    n = int(max(2, round(belief.n)))
    strategy = "corners_diagonals" if rng.uniform() < belief.shift else p.strategy
    if strategy == "corners_diagonals":
        pts = corners_diagonals(rows, cols, n)
    elif strategy == "grid":
        pts = grid_cover(rows, cols, n)
    else:
        pts = dense_random(rows, cols, n, rng)
    if len(pts) < n:  # a small lattice: fill up at random
        rest = [i for i in rng.permutation(rows * cols).tolist() if i not in pts]
        pts += rest[: n - len(pts)]
    return pts


def first_guided_point(p: SimulatedParticipant, belief: Belief, shape: tuple[int, int], rng: np.random.Generator) -> int:
    """Where a training trial's first demo goes (the teacher's own choice)."""
    return unguided_points(p, belief, shape, rng)[0]


def heatmap_choice(entropy: np.ndarray, demonstrated: list[int], rng: np.random.Generator) -> int:
    """A heatmap reader's pick: one of the three highest-entropy points not yet shown a
    demo (probabilities 0.6, 0.25, 0.15)."""
    order = [int(i) for i in np.argsort(-np.asarray(entropy), kind="stable") if int(i) not in demonstrated] or [int(np.argmax(entropy))]
    top = order[:3]
    w = np.array([0.6, 0.25, 0.15][: len(top)])
    return top[int(rng.choice(len(top), p=w / w.sum()))]


def corner_share(indices: list[int], shape: tuple[int, int]) -> float:
    """Share of demos within one cell (per axis, two along the long side) of a corner."""
    rows, cols = shape
    if not indices:
        return 0.0
    near = 0
    for i in indices:
        r, c = divmod(i, cols)
        if min(r, rows - 1 - r) <= max(0, rows // 4 - 1) + 0 and min(c, cols - 1 - c) <= max(1, cols // 7):
            near += 1
    return near / len(indices)


def own_points(p: SimulatedParticipant, belief: Belief, shape: tuple[int, int], rng: np.random.Generator) -> list[int]:
    """The teacher's own order of every grid point (``unguided_points`` first, the rest
    at random): where a training demo goes when the suggestion is not followed."""
    pts = unguided_points(p, belief, shape, rng)
    return pts + [i for i in rng.permutation(shape[0] * shape[1]).tolist() if i not in pts]


def seen_count(curve: tuple[tuple[int, float], ...] | list, given: int) -> tuple[int, bool]:
    """From the outcome map after each demo, ``(n_demos, efficacy)`` per evaluation: the
    demo count at which it first met the stop rule and True, else ``given + 2`` and False."""
    from learner.scoring import STOP_EFFICACY

    for n, efficacy in curve:
        if efficacy >= STOP_EFFICACY:
            return int(n), True
    return given + 2, False


def learn_from_outcomes(p: SimulatedParticipant, belief: Belief, demos: list[int], curve, shape: tuple[int, int],
                        max_demos: int) -> Belief:
    """``outcome_feedback``: the belief after any session whose demos were ``demos`` (grid
    indices, in order) and whose outcome map after each demo was ``curve``."""
    lr = p.learning_rate
    n_seen, met = seen_count(curve, len(demos))
    n = belief.n + lr * (min(n_seen, max_demos) - belief.n)
    shift = belief.shift + lr * min(1.0, 2 * corner_share(demos[:n_seen], shape)) * (1 - belief.shift) if met else belief.shift
    return Belief(n=n, shift=shift)


def learn(p: SimulatedParticipant, belief: Belief, trial: list[int], shape: tuple[int, int]) -> Belief:
    """``guided_drift``: the belief after a guided training trial that used the demos
    ``trial`` (grid indices)."""
    lr = p.learning_rate
    share = corner_share(trial, shape)
    return Belief(n=belief.n + lr * (len(trial) - belief.n), shift=belief.shift + lr * min(1.0, 2 * share) * (1 - belief.shift))


# ---------------------------------------------------------------- questionnaires

def tlx_answers(p: SimulatedParticipant, after_phase: str, rng: np.random.Generator) -> list[float]:
    """Six simulated NASA-TLX ratings 0-100 (multiples of 5)."""
    base = np.full(len(TLX_SUBSCALES), p.load) + rng.normal(0.0, 12.0, len(TLX_SUBSCALES))
    if after_phase != "baseline":
        shift = dict.fromkeys(TLX_SUBSCALES, 0.0)
        shift["effort"] = -8.0
        shift["performance"] = +8.0  # rated worse after training (0 = perfect, 100 = failure)
        if p.display == "heatmap":
            shift["frustration"] = -8.0
        base = base + np.array([shift[s] for s in TLX_SUBSCALES])
    return [float(x) for x in np.clip(np.round(base / 5) * 5, 0, 100)]


def sus_answers(p: SimulatedParticipant, rng: np.random.Generator) -> list[int]:
    """Ten simulated SUS answers 1-5 around the participant's SUS level."""
    level = p.sus_target / 100.0
    out = []
    for i in range(1, SUS_ITEMS + 1):
        agree = 1 + 4 * level if i % 2 == 1 else 5 - 4 * level  # odd items positive, even negative
        out.append(int(np.clip(round(agree + rng.normal(0.0, 0.6)), 1, 5)))
    return out


def interview_notes(p: SimulatedParticipant, after_phase: str, n_demos: int) -> str:
    how = {"grid": "a grid of points over the start zone, corners and points in between",
           "dense_random": "many random points, to cover the zone densely",
           "corners_diagonals": "the corners, then points along the diagonals"}[p.strategy]
    if after_phase == "baseline":
        return f"[{SIMULATION_LABEL}] Baseline: I gave {n_demos} demonstrations, {how}."
    return f"[{SIMULATION_LABEL}] After training ({after_phase}): I gave {n_demos} demonstrations; the training showed me a few well-placed points are enough."
