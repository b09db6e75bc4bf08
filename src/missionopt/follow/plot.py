"""Drawing simulated tracks over the mission figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes


def draw_tracks(ax: Axes, tracks: Mapping[str, Sequence[Sequence[float]]]) -> None:
    """Overlay ``tracks`` ({uav id: [[t, x, y, phi, omega], ...]}, as in the result JSON) as thin
    dashed black lines over the planned paths."""
    labelled = False
    for rows in tracks.values():
        data = np.asarray(rows, dtype=float)
        if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] < 3:
            continue
        ax.plot(data[:, 1], data[:, 2], color="k", ls="--", lw=0.7, zorder=4,
                label=None if labelled else "simulated track")
        labelled = True
