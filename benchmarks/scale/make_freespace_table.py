"""Build the committed free-space table of ``ph-pso`` (``src/missionopt/paths/freespace_ph.npz``).

    python benchmarks/scale/make_freespace_table.py [--seed 14] [--out PATH]

Grid: log2(d) in [0, 7] (d = chord / R_min from 1 to 128) at 6 nodes per octave, the folded
start heading phi in [0, pi] at 5 degree steps; every node and every cell centre is the best
of two seeded full ``ph-pso`` runs (see ``missionopt.paths.freespace``). The table keeps each
node's decision vector (two moduli over the chord, the arrival heading relative to the
bearing) and its length over the chord.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from missionopt.paths.freespace import TABLE_FILE
from missionopt.paths.freespace_build import build_table

LOG2_D = np.linspace(0.0, 7.0, 43)
PHI = np.linspace(0.0, math.pi, 37)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--out", default=str(TABLE_FILE))
    args = parser.parse_args()
    tic = time.perf_counter()
    table = build_table(LOG2_D, PHI, args.seed)
    table.save(args.out)
    print(f"{args.out}: {table.ratio.size} nodes, {table.good.sum()} of {table.good.size} "
          f"cells good (centre error median {np.median(table.centre_error):.2e}, "
          f"max {table.centre_error.max():.2e}) in {time.perf_counter() - tic:.0f} s")


if __name__ == "__main__":
    main()
