"""The one-word status of result files and bench rows, derived from the typed outcome."""

from __future__ import annotations

import itertools

import pytest

from missionopt.results import SolutionStatus, Termination, status_word

T, S = Termination, SolutionStatus

# (termination, claimed solution status) -> (word with the plan confirmed, word with the plan
# ruled out by the evaluator): the table of docs/reliability.md, every pair a solver can set.
TABLE = {
    (T.OPTIMAL, S.OPTIMAL): ("optimal", "infeasible"),
    (T.OPTIMAL, S.FEASIBLE): ("feasible", "infeasible"),
    (T.OPTIMAL, S.NONE): ("infeasible", "infeasible"),
    (T.TIME_LIMIT, S.OPTIMAL): ("time_limit", "time_limit"),
    (T.TIME_LIMIT, S.FEASIBLE): ("time_limit", "time_limit"),
    (T.TIME_LIMIT, S.NONE): ("time_limit", "time_limit"),
    (T.ITERATION_LIMIT, S.OPTIMAL): ("optimal", "infeasible"),
    (T.ITERATION_LIMIT, S.FEASIBLE): ("feasible", "infeasible"),
    (T.ITERATION_LIMIT, S.NONE): ("infeasible", "infeasible"),
    (T.INFEASIBLE, S.OPTIMAL): ("optimal", "infeasible"),
    (T.INFEASIBLE, S.FEASIBLE): ("feasible", "infeasible"),
    (T.INFEASIBLE, S.NONE): ("infeasible", "infeasible"),
    (T.ERROR, S.OPTIMAL): ("optimal", "infeasible"),
    (T.ERROR, S.FEASIBLE): ("feasible", "infeasible"),  # failed, yet holds a checked plan
    (T.ERROR, S.NONE): ("error", "error"),
    (T.INTERRUPTED, S.OPTIMAL): ("optimal", "infeasible"),
    (T.INTERRUPTED, S.FEASIBLE): ("feasible", "infeasible"),
    (T.INTERRUPTED, S.NONE): ("infeasible", "infeasible"),
}


def test_the_table_covers_every_pair() -> None:
    assert set(TABLE) == set(itertools.product(Termination, SolutionStatus))


@pytest.mark.parametrize(("termination", "claim"), sorted(TABLE))
def test_status_word_follows_the_table(termination: Termination, claim: SolutionStatus
                                       ) -> None:
    kept, ruled_out = TABLE[termination, claim]
    assert status_word(termination, claim) == kept
    assert status_word(termination, claim, has_plan=True) == kept
    assert status_word(termination, claim, has_plan=False) == ruled_out
