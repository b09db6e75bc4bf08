"""The allocation MILP written to a file, as the exact method solves it, for another solver."""

from __future__ import annotations

import os
from typing import Any

from ..allocation import (
    AllocatorResult,
)
from ..budget import Budget
from ..scenario import Scenario
from .options import SolveInputError, SolveOptions, check_options
from .stages import estimated_problem


def export_milp(scenario: Scenario, path: str | os.PathLike[str], fmt: str = "lp",
                options: SolveOptions | None = None, **overrides: Any) -> AllocatorResult:
    """Write the allocation MILP of ``scenario`` as the exact method solves it: legs from
    ``options.estimator`` (seeded as :func:`plan` seeds it), the ``milp`` allocator's
    refinement, then the model with its final breakpoints written to ``path`` (``lp`` or
    ``mps``), all within ``options.time_limit`` (:class:`ExportTimeLimit` when the model
    cannot be built and written by then: nothing is written). Returns that solve's result,
    whose ``bound`` and plan the file's optimum can be checked against."""
    from dataclasses import replace

    from ..allocation.milp import EXPORT_FORMATS, AllocationMILP, WriteTimeLimit
    from ..paths import spawn_seeds

    options = replace(options or SolveOptions(), allocator="milp", planner="none", **overrides)
    if fmt not in EXPORT_FORMATS:
        raise SolveInputError(f"unknown model format {fmt!r} "
                              f"(use {' or '.join(EXPORT_FORMATS)})")
    check_options(scenario, options)
    seeds = spawn_seeds(options.seed, 3) if options.seed is not None else [None] * 3
    # One budget for the legs (late ones get their chord length, as in solve), the build,
    # the refinement and the writing; a model that cannot be built and written within it is
    # not written at all.
    budget = Budget.seconds(options.time_limit)
    problem = estimated_problem(scenario, options, seeds[0], budget)
    milp = AllocationMILP(problem, budget=budget)
    if milp.interrupted is not None:
        raise ExportTimeLimit(f"the model was not built within --time-limit "
                              f"{options.time_limit:g} s ({milp.interrupted} and the rest "
                              "not built); nothing written")
    left = budget.remaining()
    # Writing walks every row as building did, several times slower: that time is kept back
    # from the refinement.
    refining = budget if left is None else budget.capped(left - WRITE_PER_BUILD
                                                          * milp.build_time)
    result = milp.solve(refining, seed=seeds[1])
    try:
        milp.write(path, fmt, budget)
    except WriteTimeLimit as exc:
        raise ExportTimeLimit(f"the model was not written within --time-limit "
                              f"{options.time_limit:g} s ({exc}); nothing written") from None
    return result


# Seconds of writing (LP, or LP then MPS) per second of the model's build, kept back from the
# refinement (measured at 10 x 40 coalitions: build 2.8 s, LP 8.6 s, MPS conversion 3.6 s).
WRITE_PER_BUILD = 5.0


class ExportTimeLimit(Exception):
    """``export_milp`` could not build and write the model within its time limit; nothing
    was written."""
