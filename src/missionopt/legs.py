"""The table of leg lengths: what the path layer hands the allocation layer (no geometry)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LegTable:
    """Leg lengths in metres: ``start_leg[i, j]`` from UAV i's start pose to target j and
    ``leg[i, m, j]`` from target m to target j for UAV i (the diagonal is unused)."""

    start_leg: np.ndarray
    leg: np.ndarray
    estimator: str = "custom"

    def __post_init__(self) -> None:
        n, m = self.start_leg.shape
        if self.leg.shape != (n, m, m):
            raise ValueError(f"leg table shape {self.leg.shape} does not match start legs "
                             f"{self.start_leg.shape}: expected {(n, m, m)}")
        if not (np.all(np.isfinite(self.start_leg)) and np.all(np.isfinite(self.leg))):
            raise ValueError("leg table holds non-finite lengths")
