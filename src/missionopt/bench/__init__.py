"""Benchmarks: instance generation, suite discovery, sweeps (local processes or Dask), reports.

``generate_suite`` writes random scenarios; ``run_bench(BenchOptions(...))`` runs every
(instance, solver, seed) of the suites found, writes ``results.jsonl`` as runs finish and
``results.csv``, ``results.json`` and figures at the end, and returns a :class:`BenchReport`.
"""

from .generate import DISTRIBUTIONS, generate_scenario, generate_suite
from .report import CSV_COLUMNS, BenchReport, add_gaps, format_summary, summarise
from .runner import BenchOptions, RunSpec, execute, run_bench, run_seeds
from .suites import Instance, Suite, discover

__all__ = [
    "CSV_COLUMNS",
    "DISTRIBUTIONS",
    "BenchOptions",
    "BenchReport",
    "Instance",
    "RunSpec",
    "Suite",
    "add_gaps",
    "discover",
    "execute",
    "format_summary",
    "generate_scenario",
    "generate_suite",
    "run_bench",
    "run_seeds",
    "summarise",
]
