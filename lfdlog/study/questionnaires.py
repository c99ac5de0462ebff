"""Questionnaire scoring (pure): NASA-TLX, SUS and interview notes.

* NASA-TLX (Hart & Staveland 1988): six subscales rated 0-100 (mental, physical,
  temporal demand, performance, effort, frustration). Raw TLX = their mean. The
  weighted TLX uses the 15 pairwise comparisons: for each pair (in the order of
  ``TLX_PAIRS``) the subscale the participant judged more important; a subscale's
  weight is how often it was chosen (0-5, the weights sum to 15) and the weighted TLX
  is sum(weight x rating) / 15.
* SUS (Brooke 1996): ten items answered 1-5. Odd items score (answer - 1), even items
  (5 - answer); the sum times 2.5 gives 0-100.
* Interview notes: free text, non-empty, at most ``MAX_NOTES_CHARS`` characters.

Bad answers raise ``InvalidInputError`` naming what was wrong; nothing is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import combinations

from ..errors import InvalidInputError

TLX_SUBSCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
TLX_PAIRS = tuple(combinations(TLX_SUBSCALES, 2))  # 15 pairs, in this order
INSTRUMENTS = ("nasa_tlx", "sus", "interview")
SUS_ITEMS = 10
SUS_BENCHMARK = 68.0  # Sauro & Lewis (2012): the mean over 446 studies
MAX_NOTES_CHARS = 20_000


def _numbers(values: Sequence[object], n: int, what: str) -> list[float]:
    if len(values) != n:
        raise InvalidInputError(f"{what} needs {n} answers, got {len(values)}")
    out = []
    for i, v in enumerate(values, 1):
        if isinstance(v, bool):
            raise InvalidInputError(f"{what} answer {i} must be a number, got {v!r}")
        try:
            x = float(v)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise InvalidInputError(f"{what} answer {i} must be a number, got {v!r}") from None
        if not math.isfinite(x):
            raise InvalidInputError(f"{what} answer {i} must be finite, got {v!r}")
        out.append(x)
    return out


def tlx_weights(pairwise: Sequence[str]) -> tuple[int, ...]:
    """The six TLX weights (tallies 0-5, sum 15) from the 15 pairwise choices."""
    if len(pairwise) != len(TLX_PAIRS):
        raise InvalidInputError(f"NASA-TLX pairwise weights need {len(TLX_PAIRS)} choices (one per pair), got {len(pairwise)}")
    tally = dict.fromkeys(TLX_SUBSCALES, 0)
    for i, (choice, pair) in enumerate(zip(pairwise, TLX_PAIRS), 1):
        if choice not in pair:
            raise InvalidInputError(f"NASA-TLX pair {i} is {pair[0]} vs {pair[1]}: the choice must be one of them, got {choice!r}")
        tally[choice] += 1
    return tuple(tally[s] for s in TLX_SUBSCALES)


def score_tlx(ratings: Sequence[object], pairwise: Sequence[str] = ()) -> tuple[float, float | None]:
    """(raw TLX, weighted TLX or None) of six ratings 0-100 (``TLX_SUBSCALES`` order)."""
    r = _numbers(ratings, len(TLX_SUBSCALES), "NASA-TLX")
    for name, x in zip(TLX_SUBSCALES, r):
        if not 0.0 <= x <= 100.0:
            raise InvalidInputError(f"NASA-TLX {name} must be 0-100, got {x:g}")
    raw = sum(r) / len(r)
    if not pairwise:
        return raw, None
    w = tlx_weights(pairwise)
    return raw, sum(wi * ri for wi, ri in zip(w, r)) / len(TLX_PAIRS)


def score_sus(answers: Sequence[object]) -> float:
    """The SUS score 0-100 of ten answers 1-5 (odd items: a - 1, even items: 5 - a; sum x 2.5)."""
    a = _numbers(answers, SUS_ITEMS, "SUS")
    total = 0.0
    for i, x in enumerate(a, 1):
        if x != int(x) or not 1 <= x <= 5:
            raise InvalidInputError(f"SUS item {i} must be a whole number 1-5, got {x:g}")
        total += (x - 1) if i % 2 == 1 else (5 - x)
    return total * 2.5


def check_notes(text: str) -> str:
    """Interview notes, stripped; refused when empty or longer than ``MAX_NOTES_CHARS``."""
    t = text.strip() if isinstance(text, str) else ""
    if not t:
        raise InvalidInputError("interview notes are empty: give the notes' text")
    if len(t) > MAX_NOTES_CHARS:
        raise InvalidInputError(f"interview notes have at most {MAX_NOTES_CHARS} characters, got {len(t)}")
    return t


def build_answer(
    instrument: str,
    after_phase: str,
    *,
    tlx: Sequence[object] = (),
    pairwise: Sequence[str] = (),
    sus: Sequence[object] = (),
    text: str = "",
    simulated: bool = False,
):
    """The scored ``QuestionnaireAnswered`` event (payload) for one instrument; answers
    that belong to another instrument are refused, so nothing is silently dropped."""
    from ..events import QuestionnaireAnswered

    given = {"nasa_tlx": bool(tlx) or bool(pairwise), "sus": bool(sus), "interview": bool(text)}
    if instrument not in INSTRUMENTS:
        raise InvalidInputError(f"questionnaire must be one of {INSTRUMENTS}, got {instrument!r}")
    others = [k for k, v in given.items() if v and k != instrument]
    if others:
        raise InvalidInputError(f"answers for {', '.join(others)} given with {instrument}: answer one questionnaire at a time")
    if instrument == "nasa_tlx":
        raw, weighted = score_tlx(tlx, pairwise)
        return QuestionnaireAnswered(instrument="nasa_tlx", after_phase=after_phase, answers=tuple(float(x) for x in tlx),  # type: ignore[arg-type]
                                     pairwise=tuple(pairwise), score=raw, weighted_score=weighted, simulated=simulated)
    if instrument == "sus":
        score = score_sus(sus)
        return QuestionnaireAnswered(instrument="sus", after_phase=after_phase, answers=tuple(float(x) for x in sus),  # type: ignore[arg-type]
                                     score=score, simulated=simulated)
    return QuestionnaireAnswered(instrument="interview", after_phase=after_phase, text=check_notes(text), simulated=simulated)


def rescore(event) -> str | None:
    """What is wrong with a recorded ``QuestionnaireAnswered`` (its score against a new
    scoring of its answers), or None."""
    try:
        again = build_answer(event.instrument, event.after_phase, tlx=event.answers if event.instrument == "nasa_tlx" else (),
                             pairwise=event.pairwise, sus=event.answers if event.instrument == "sus" else (),
                             text=event.text, simulated=event.simulated)
    except InvalidInputError as exc:
        return f"its answers are invalid ({exc})"
    if again.score != event.score or again.weighted_score != event.weighted_score:
        return f"its score {event.score} does not follow from its answers ({again.score})"
    return None
