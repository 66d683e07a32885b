"""Where the agent has been, around it: the `visit_map` model option (beyond the paper).

The shipped policies revisit: 36-39% of their moves enter a 0.5 m cell they had entered
before, against FBE's 9-16%, and they run out the 500 steps in over half the episodes
(docs/finding-objects.md). With `ModelConfig.visit_map` the observation token also carries
an egocentric grid of how often each nearby cell was visited, computed from the poses alone
(gps and compass), the same way in training (from a demo's recorded poses) and at inference
(from the episode's poses so far): nothing is rendered, and no demo needs collecting again.

The grid: SIZE x SIZE cells of CELL_M metres, centred on the agent and turned with its
heading (row i: forward offset i - SIZE // 2 cells, column j: left offset j - SIZE // 2);
each value is log(1 + visits) / log(1 + CAP) clipped to 1, where a visit is one model step
spent in the world cell (of a CELL_M grid in the episode's start frame) that the offset
falls in. The agent's own cell counts the current step.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

SIZE = 5
CELL_M = 0.5
CAP = 10
FEATURES = SIZE * SIZE

_HALF = SIZE // 2
_OFFSETS = [((i - _HALF) * CELL_M, (j - _HALF) * CELL_M) for i in range(SIZE) for j in range(SIZE)]
_SCALE = 1.0 / math.log1p(CAP)


def _cell(x: float, y: float) -> tuple[int, int]:
    return math.floor(x / CELL_M), math.floor(y / CELL_M)


class VisitGrid:
    """One episode's visit counts; `step(gps, heading)` records the pose and returns the
    egocentric grid (FEATURES,) float32 around it."""

    def __init__(self):
        self.counts: Counter = Counter()

    def reset(self) -> None:
        self.counts.clear()

    def step(self, gps, heading: float) -> np.ndarray:
        x, y, h = float(gps[0]), float(gps[1]), float(heading)
        self.counts[_cell(x, y)] += 1
        c, s = math.cos(h), math.sin(h)
        out = np.empty(FEATURES, np.float32)
        for k, (f, l) in enumerate(_OFFSETS):
            n = self.counts.get(_cell(x + c * f - s * l, y + s * f + c * l), 0)
            out[k] = min(1.0, math.log1p(n) * _SCALE)
        return out


def visit_features(gps: np.ndarray, compass: np.ndarray) -> np.ndarray:
    """(T, 2) positions and (T,) or (T, 1) headings of one episode's model steps -> the
    (T, FEATURES) grids the policy sees at each of them."""
    grid = VisitGrid()
    heading = np.asarray(compass, np.float64).reshape(-1)
    out = np.zeros((len(heading), FEATURES), np.float32)
    for t in range(len(heading)):
        out[t] = grid.step(gps[t], heading[t])
    return out
