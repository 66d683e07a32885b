"""Depth-sensor noise models.

The D435 model follows Intel's stereo depth error formula: RMS error grows with the square
of distance, sigma_z = z^2 * s / (f * B), with s the subpixel disparity error, f the focal
length in pixels of the sensor's native mode and B the stereo baseline (reference card §3).
Real stereo depth also has holes (zeros) where matching fails: at depth discontinuities,
where one camera sees what the other cannot, and outside the working range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from rimbench.errors import RimbenchError


@dataclass(frozen=True)
class D435DepthNoise:
    subpixel: float = 0.08        # disparity RMS error (px)
    focal_px: float = 425.0       # focal length of the 848x480 depth mode (px)
    baseline: float = 0.05        # stereo baseline (m)
    min_range: float = 0.2        # nearer than this the sensor returns 0
    max_range: float = 10.0       # farther than this it returns 0
    edge_jump: float = 0.05       # relative depth jump that marks an occlusion edge
    edge_hole_prob: float = 0.6   # probability that an edge pixel is a hole
    dropout_prob: float = 0.002   # random isolated holes elsewhere

    def sigma(self, z: np.ndarray | float) -> np.ndarray | float:
        """Depth RMS error (m) at distance z (m)."""
        return np.square(z) * self.subpixel / (self.focal_px * self.baseline)

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of a metric depth image (H, W); holes read 0."""
        z = np.asarray(depth, dtype=np.float32)
        noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * self.sigma(z).astype(np.float32)
        # Occlusion edges: a neighbour more than edge_jump (relative) nearer or farther.
        dmax = ndimage.maximum_filter(z, size=3)
        dmin = ndimage.minimum_filter(z, size=3)
        edges = (dmax - dmin) > self.edge_jump * np.maximum(dmin, 1e-3)
        holes = (edges & (rng.random(z.shape) < self.edge_hole_prob))
        holes |= rng.random(z.shape) < self.dropout_prob
        holes |= (z < self.min_range) | (z > self.max_range)
        noisy[holes] = 0.0
        return noisy


NOISE_MODELS = {"none": None, "d435": D435DepthNoise()}


def noise_model(name: str) -> D435DepthNoise | None:
    try:
        return NOISE_MODELS[name]
    except KeyError:
        raise RimbenchError(f"unknown depth noise model '{name}'; expected one of "
                            f"{', '.join(NOISE_MODELS)}") from None
