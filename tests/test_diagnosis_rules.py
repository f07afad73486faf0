"""The verdict's limit-cycle rule (plc_runtime.diagnosis.limit_cycle_decides) and the families'
rescoring, which must give diagnose()'s verdicts from the stored evidence (it is how a refit or
a rule is scored on thousands of loops without diagnosing them again: docs/diagnosis.md)."""

from __future__ import annotations

import math

import pytest

from plc_runtime.diagnosis import LC_MIN_CYCLES, LC_MIN_PERIOD_SAMPLES, limit_cycle_decides
from plc_runtime.diagnosis.verdict import CLEAR_INDEX_LOGIT, STICTION_AT, Vote, decide
from sim_rig.diagnosis_families import evaluate, rescore


@pytest.mark.parametrize(
    ("oscillating", "spp", "cycles", "integrating", "guessed", "want"),
    [
        (True, 100.0, 40.0, True, False, True),  # the rig's tank: a long, resolved cycle
        (True, 100.0, 40.0, False, True, True),  # type only guessed: the same
        (True, 100.0, 40.0, False, False, False),  # a tagged flow loop: the index decides
        (False, 100.0, 40.0, True, True, False),  # no oscillation, no limit cycle to read
        (True, LC_MIN_PERIOD_SAMPLES - 1, 40.0, True, True, False),  # 10 s DCS data, coarse
        (True, 100.0, LC_MIN_CYCLES - 1, True, True, False),  # too few periods (2 h export)
        (True, LC_MIN_PERIOD_SAMPLES, LC_MIN_CYCLES, True, False, True),  # the bounds count
    ],
)
def test_the_limit_cycle_tests_decide_only_on_a_resolved_cycle(
    oscillating: bool, spp: float, cycles: float, integrating: bool, guessed: bool, want: bool
) -> None:
    assert limit_cycle_decides(oscillating, spp, cycles, integrating, guessed) is want


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("profile", "use_tag"), [("mixed", False), ("dcs10", True)])
def test_rescoring_the_evidence_gives_diagnoses_verdicts(profile: str, use_tag: bool) -> None:
    """Loops of a seed the docs' figures do not use, tagged and untagged: the rescored verdict
    and index are the diagnosis' own, loop by loop."""
    rows = evaluate(14, "train", seed=7, use_tag=use_tag, profile=profile)
    again = rescore(rows)
    assert [r["verdict"] for r in again] == [r["verdict"] for r in rows]
    for a, r in zip(again, rows, strict=True):
        assert (a["index"] is None) == (r["index"] is None)
        if r["index"] is not None:
            assert a["index"] == pytest.approx(r["index"], abs=1e-12)


def _votes(*decisions: str) -> list[Vote]:
    return [Vote(f"test{i}", d, "") for i, d in enumerate(decisions)]


@pytest.mark.parametrize(
    ("index", "votes", "want"),
    [
        # two tests that agree against none decide, whatever the index
        (0.99, ("no stiction", "no stiction", "not applicable"), "no stiction"),
        (0.01, ("stiction", "stiction", "not applicable"), "stiction"),
        # a lone test decides against an index that is not clear (the rig's sine loads at 60 s:
        # index 0.67 and 0.83, over the threshold, and He's curve fit says a sine)
        (0.67, ("no stiction", "undecided", "not applicable"), "no stiction"),
        (0.30, ("stiction", "undecided", "not applicable"), "stiction"),
        # ... but not against a clear one (the bar's He 20/8 valve: index 0.9998, the curve fit
        # on the level reads its cycle as a sine)
        (0.9998, ("no stiction", "undecided", "not applicable"), "stiction"),
        (0.01, ("stiction", "undecided", "not applicable"), "no stiction"),
        # two against one is a margin of one too
        (0.9998, ("no stiction", "no stiction", "stiction"), "stiction"),
        # a tie leaves the verdict to the index
        (0.99, ("stiction", "no stiction", "undecided"), "stiction"),
    ],
)
def test_a_margin_of_one_limit_cycle_vote_does_not_overrule_a_clear_index(
    index: float, votes: tuple[str, ...], want: str
) -> None:
    cls = "integrating"

    def beyond(p: float) -> float:  # log-odds beyond the class's threshold
        return math.log(p / (1 - p)) - math.log(STICTION_AT[cls] / (1 - STICTION_AT[cls]))

    # the cases above straddle the bounds
    assert beyond(0.9998) > CLEAR_INDEX_LOGIT and beyond(0.01) < -CLEAR_INDEX_LOGIT
    assert 0 < beyond(0.67) < CLEAR_INDEX_LOGIT and -CLEAR_INDEX_LOGIT < beyond(0.30) < 0
    v = _votes(*votes)
    verdict, _ = decide(index, {x.test: x.decision for x in v}, True, v, cls)
    assert verdict == want
