"""Allocators for the bench tests, importable by spawned workers (``BenchOptions.plugins``)."""

from __future__ import annotations

from missionopt.allocation import AllocationProblem, AllocatorResult, register_allocator


@register_allocator("test-failing")
def failing_allocator(problem: AllocationProblem, **_: object) -> AllocatorResult:
    raise RuntimeError(f"deliberate failure on {problem.name}")
