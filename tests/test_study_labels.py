"""Numbers and names in the study's figures, said as people say them."""

from __future__ import annotations

from lfdlog.study.locations import count, group_label


def test_counts_agree_with_their_number() -> None:
    assert count(1, "session") == "1 session" and count(3, "session") == "3 sessions" and count(2.5, "demo") == "2.5 demos"


def test_a_group_named_for_its_display_says_it_once() -> None:
    assert group_label("heatmap", "heatmap") == "heatmap" and group_label("A", "single") == "A (single)"
