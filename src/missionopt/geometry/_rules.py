"""The quadrature rules and constants of the PH kernels, for the compiled ones and their twin."""

from __future__ import annotations

import numpy as np

GL8_X, GL8_W = np.polynomial.legendre.leggauss(8)
_GL16_X, _GL16_W = np.polynomial.legendre.leggauss(16)
# The 16-node rule on [0, 1], for ranking branches.
GL16_T = 0.5 * (_GL16_X + 1.0)
GL16_W = 0.5 * _GL16_W
UNIFORM_EDGES = np.linspace(0.0, 1.0, 9)
# Refinement levels of the graded partition around a near-zero of w.
MAX_LEVELS = 12
# Coefficients of the curvature-extremum polynomial below this (relative) count as zero.
DEGREE_TOL = 1e-12
# Edges of the graded partition: the uniform ones, and per zero its centre and 2 x levels.
EDGES = 9 + 2 * (1 + 2 * MAX_LEVELS)
THIRD = 1.0 / 3.0
FIFTH = 1.0 / 5.0

# Columns of the kernels' ``leg_fitness``, in shape.Evaluation's field order.
FITNESS_FIELDS = ("length", "energy", "cost", "curvature", "curvature_violation",
                  "clearance_violation", "region_violation", "join_jump", "join_penalty",
                  "violation", "feasible", "fitness", "arrival_heading")
