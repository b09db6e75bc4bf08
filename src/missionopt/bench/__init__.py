"""Benchmarks: instance generation, suite discovery, sweeps (local processes or Dask), reports."""

from .generate import DISTRIBUTIONS, generate_scenario, generate_suite

__all__ = ["DISTRIBUTIONS", "generate_scenario", "generate_suite"]
