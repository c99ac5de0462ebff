"""Questionnaire scoring against hand-computed values, and refusals (nothing scored)."""

from __future__ import annotations

import math

import pytest

from lfdlog.errors import InvalidInputError
from lfdlog.study.questionnaires import TLX_PAIRS, build_answer, rescore, score_sus, score_tlx, tlx_weights


@pytest.mark.parametrize(
    "answers, expected",
    [
        ([5, 1, 5, 1, 5, 1, 5, 1, 5, 1], 100.0),  # best answer everywhere
        ([1, 5, 1, 5, 1, 5, 1, 5, 1, 5], 0.0),
        ([3] * 10, 50.0),
        ([4, 2, 4, 2, 4, 2, 4, 2, 4, 2], 75.0),  # (3 + 3) x 5 x 2.5
        # odd: 3+4+2+3+4 = 16, even: 4+3+3+4+2 = 16 -> 32 x 2.5
        ([4, 1, 5, 2, 3, 2, 4, 1, 5, 3], 80.0),
    ],
)
def test_sus_by_hand(answers, expected):
    assert score_sus(answers) == expected


def test_raw_and_weighted_tlx_by_hand():
    ratings = [40, 30, 60, 20, 50, 10]
    raw, weighted = score_tlx(ratings)
    assert raw == 35.0 and weighted is None  # 210 / 6
    first = [a for a, _ in TLX_PAIRS]  # always the first of the pair: weights 5, 4, 3, 2, 1, 0
    assert tlx_weights(first) == (5, 4, 3, 2, 1, 0)
    raw, weighted = score_tlx(ratings, first)
    assert raw == 35.0
    assert math.isclose(weighted, (5 * 40 + 4 * 30 + 3 * 60 + 2 * 20 + 1 * 50) / 15)  # 39.33


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: score_sus([3] * 9), "SUS needs 10 answers, got 9"),
        (lambda: score_sus([3] * 9 + [6]), "SUS item 10 must be a whole number 1-5, got 6"),
        (lambda: score_sus([0] + [3] * 9), "SUS item 1 must be a whole number 1-5, got 0"),
        (lambda: score_sus([2.5] + [3] * 9), "SUS item 1 must be a whole number 1-5, got 2.5"),
        (lambda: score_sus(["x"] + [3] * 9), "SUS answer 1 must be a number"),
        (lambda: score_tlx([10, 20, 30, 40, 50]), "NASA-TLX needs 6 answers, got 5"),
        (lambda: score_tlx([10, 20, 30, 40, 50, 101]), "NASA-TLX frustration must be 0-100, got 101"),
        (lambda: score_tlx([-1, 20, 30, 40, 50, 60]), "NASA-TLX mental must be 0-100, got -1"),
        (lambda: score_tlx([float("nan"), 20, 30, 40, 50, 60]), "must be finite"),
        (lambda: score_tlx([10] * 6, ["mental"] * 14), "need 15 choices"),
        (lambda: score_tlx([10] * 6, ["effort"] + ["mental"] * 14), "pair 1 is mental vs physical"),
        (lambda: build_answer("interview", "baseline", text="   "), "interview notes are empty"),
        (lambda: build_answer("sus", "training", sus=[3] * 10, text="hello"), "answers for interview given with sus"),
        (lambda: build_answer("mood", "training"), "questionnaire must be one of"),
    ],
)
def test_bad_answers_are_refused(call, message):
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(")):
        call()


def test_a_recorded_score_that_does_not_follow_from_its_answers_is_named():
    good = build_answer("sus", "training", sus=[4, 1, 5, 2, 3, 2, 4, 1, 5, 3])
    assert good.score == 80.0 and rescore(good) is None
    forged = good.model_copy(update={"score": 95.0})
    assert "does not follow from its answers (80.0)" in rescore(forged)
