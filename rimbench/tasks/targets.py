"""Per-frame ground-truth targets, computed from an observation and the agent's pose: shared
by encoder pretraining, demonstrations and the privileged (ground-truth) goal detector.

- `semantic_targets`: per-category presence and pixel fraction of one semantic frame (the
  reference card's semantic-prediction targets).
- `egocentric_map`: the agent-centred 2 x M x M obstacle / explored map (reference card:
  48 x 48 cells of 25 cm) cut from an FBE-style start-frame occupancy map.
"""

from __future__ import annotations

import math

import numpy as np

# A category is "present" when it covers at least this fraction of the image (0.1%: ~19
# pixels at 160x120), so a single stray edge pixel does not count.
PRESENCE_FRACTION = 0.001


def semantic_targets(semantic: np.ndarray, num_categories: int) -> tuple[np.ndarray, np.ndarray]:
    """semantic (..., H, W[, 1]) int category ids (-1 = none) -> presence bool (..., C),
    area float32 (..., C) pixel fractions."""
    sem = np.asarray(semantic)
    if sem.shape[-1] == 1:
        sem = sem[..., 0]
    lead, pixels = sem.shape[:-2], sem.shape[-2] * sem.shape[-1]
    flat = sem.reshape(-1, pixels).astype(np.int64)
    counts = np.zeros((flat.shape[0], num_categories + 1), np.int64)
    rows = np.repeat(np.arange(flat.shape[0]), pixels)
    np.add.at(counts, (rows, np.where(flat >= 0, flat, num_categories).ravel()), 1)
    area = (counts[:, :num_categories] / float(pixels)).astype(np.float32)
    return (area >= PRESENCE_FRACTION).reshape(*lead, num_categories), area.reshape(*lead, num_categories)


def egocentric_map(obstacle: np.ndarray, explored: np.ndarray, fine_cell: float, half_extent: float,
                   position, heading: float, cells: int = 48, cell: float = 0.25) -> np.ndarray:
    """A start-frame map (n x n fine cells, index (i, j) = (x, y), origin at the map centre
    minus half_extent) -> agent-centred (2, cells, cells) bool: [obstacle, explored].

    Row r runs forward from the agent (r = cells/2 is the agent's cell row), column c runs to
    the agent's left; a target cell is set when any fine cell inside it is set (sampled on a
    grid of fine-cell spacing).
    """
    sub = max(1, int(round(cell / fine_cell)))
    offsets = (np.arange(sub) + 0.5) / sub * cell                       # inside one cell
    axis = (np.arange(cells) - cells / 2) * cell
    fwd = (axis[:, None] + offsets[None, :]).ravel()                     # cells*sub
    left = fwd.copy()
    F, L = np.meshgrid(fwd, left, indexing="ij")
    c, s = math.cos(heading), math.sin(heading)
    X = position[0] + c * F - s * L
    Y = position[1] + s * F + c * L
    i = np.floor((X + half_extent) / fine_cell).astype(np.int64)
    j = np.floor((Y + half_extent) / fine_cell).astype(np.int64)
    n = obstacle.shape[0]
    inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
    i, j = np.clip(i, 0, n - 1), np.clip(j, 0, n - 1)
    out = np.empty((2, cells, cells), bool)
    for k, grid in enumerate((obstacle, explored)):
        fine = grid[i, j] & inside
        out[k] = fine.reshape(cells, sub, cells, sub).any(axis=(1, 3))
    return out
