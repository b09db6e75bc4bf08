"""The allocation MILP written to a file, as the exact method solves it, for another solver."""

from __future__ import annotations

import os
import time
from typing import Any

from .. import deadline
from ..allocation import (
    AllocatorResult,
)
from ..scenario import Scenario
from .options import SolveInputError, SolveOptions, check_options
from .stages import estimated_problem


def export_milp(scenario: Scenario, path: str | os.PathLike[str], fmt: str = "lp",
                options: SolveOptions | None = None, **overrides: Any) -> AllocatorResult:
    """Write the allocation MILP of ``scenario`` as the exact method solves it: legs from
    ``options.estimator`` (seeded as :func:`plan` seeds it, without a time limit), the
    ``milp`` allocator's refinement run within ``options.time_limit``, then the model with
    its final breakpoints written to ``path`` (``lp`` or ``mps``). Returns that solve's
    result, whose ``bound`` and plan the file's optimum can be checked against."""
    from dataclasses import replace

    from ..allocation.milp import EXPORT_FORMATS, AllocationMILP
    from ..paths import spawn_seeds

    options = replace(options or SolveOptions(), allocator="milp", planner="none", **overrides)
    if fmt not in EXPORT_FORMATS:
        raise SolveInputError(f"unknown model format {fmt!r} "
                              f"(use {' or '.join(EXPORT_FORMATS)})")
    check_options(scenario, options)
    seeds = spawn_seeds(options.seed, 3) if options.seed is not None else [None] * 3
    started = time.perf_counter()
    # The budget covers the leg estimates too (legs after it get their visibility-graph
    # length, as in solve); the model is always built and written whole.
    stop = None if options.time_limit is None else time.monotonic() + options.time_limit
    with deadline.deadline_at(stop):
        problem = estimated_problem(scenario, options, seeds[0])
    milp = AllocationMILP(problem)
    remaining = (None if options.time_limit is None
                 else max(0.0, options.time_limit - (time.perf_counter() - started)))
    result = milp.solve(remaining, seed=seeds[1])
    milp.write(path, fmt)
    return result
