"""Cameras as data: a CameraSpec dataclass and the table of named presets.

Angles are degrees here because the paper and the datasheets speak degrees; the world
builder converts. Tilt is the camera pitch from the horizon, negative = looking down
(the paper's "tilt -20"). Height is the optical centre's height above the floor; on a robot
with a lifting joint (TIAGo++'s torso) it is reached through that joint, see World.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rimbench.errors import RimbenchError
from rimbench.sim.noise import NOISE_MODELS, D435DepthNoise, noise_model


@dataclass(frozen=True)
class CameraSpec:
    name: str = "custom"
    robot: str = "tiago_dual"                 # embodiment the camera is carried by
    width: int = 640
    height: int = 480
    hfov_deg: float = 79.0
    vfov_deg: float | None = None             # None: square pixels, derived from hfov and aspect
    mount: str | None = None                  # mount link; None: the embodiment's camera mount
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)   # optical centre in the mount frame (m)
    height_m: float | None = None             # above the floor; None: wherever the mount is at rest
    tilt_deg: float = 0.0
    depth_range: tuple[float, float] = (0.5, 5.0)   # depth is clipped to this (m)
    noise: str = "none"                       # depth noise model, a key of NOISE_MODELS

    def __post_init__(self):
        for field in ("width", "height"):
            value = getattr(self, field)
            if not isinstance(value, int) or not 8 <= value <= 4096:
                raise RimbenchError(f"camera {self.name}: {field}={value!r} must be an integer "
                                    f"pixel count in 8..4096")
        for field in ("hfov_deg", "vfov_deg"):
            value = getattr(self, field)
            if value is not None and not 1.0 <= value <= 170.0:
                raise RimbenchError(f"camera {self.name}: {field}={value!r} must be in 1..170 deg")
        near, far = self.depth_range
        if not 0.0 < near < far:
            raise RimbenchError(f"camera {self.name}: depth_range={self.depth_range!r} needs "
                                f"0 < min < max")
        if self.height_m is not None and not 0.0 < self.height_m < 5.0:
            raise RimbenchError(f"camera {self.name}: height_m={self.height_m!r} must be in 0..5 m")
        if not -90.0 <= self.tilt_deg <= 90.0:
            raise RimbenchError(f"camera {self.name}: tilt_deg={self.tilt_deg!r} must be in "
                                f"-90..90 deg")
        if len(self.offset) != 3:
            raise RimbenchError(f"camera {self.name}: offset={self.offset!r} needs 3 values")
        if self.noise not in NOISE_MODELS:
            raise RimbenchError(f"camera {self.name}: unknown noise model {self.noise!r}; "
                                f"expected one of {', '.join(NOISE_MODELS)}")

    @property
    def vfov(self) -> float:
        """Vertical field of view in degrees (derived for square pixels if not given)."""
        if self.vfov_deg is not None:
            return self.vfov_deg
        half = math.atan(math.tan(math.radians(self.hfov_deg) / 2) * self.height / self.width)
        return math.degrees(2 * half)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """Pinhole (fx, fy, cx, cy) in pixels; the principal point is the image centre."""
        fx = self.width / 2 / math.tan(math.radians(self.hfov_deg) / 2)
        fy = self.height / 2 / math.tan(math.radians(self.vfov) / 2)
        return fx, fy, self.width / 2, self.height / 2

    @property
    def noise_model(self) -> D435DepthNoise | None:
        return noise_model(self.noise)

    def replace(self, **overrides) -> "CameraSpec":
        """A copy with some fields changed; None values are ignored (unset CLI options)."""
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise RimbenchError(f"unknown camera field(s) {', '.join(unknown)}; expected "
                                f"{', '.join(sorted(fields))}")
        changes = {k: v for k, v in overrides.items() if v is not None}
        for key in ("offset", "depth_range"):
            if key in changes:
                changes[key] = tuple(float(v) for v in changes[key])
        return dataclasses.replace(self, **changes)


# The one table of camera presets (reference card §1 and §3).
CAMERA_PRESETS: dict[str, CameraSpec] = {
    # Habitat ObjectNav challenge sensor on the paper's 0.18 m simulated agent.
    "habitat": CameraSpec(name="habitat", robot="habitat_agent", width=640, height=480,
                          hfov_deg=79.0, height_m=0.88, tilt_deg=0.0),
    # The paper's real-robot study: a D435 on the TIAGo++ head, cropped to 55 x 42 deg.
    "tiago-d435": CameraSpec(name="tiago-d435", robot="tiago_dual", width=640, height=480,
                             hfov_deg=55.0, vfov_deg=42.0, height_m=1.20, tilt_deg=0.0),
    "tiago-d435-tilt20": CameraSpec(name="tiago-d435-tilt20", robot="tiago_dual", width=640,
                                    height=480, hfov_deg=55.0, vfov_deg=42.0, height_m=1.20,
                                    tilt_deg=-20.0),
    # The D435's full RGB field of view (69 x 42 deg, 16:9).
    "d435-native": CameraSpec(name="d435-native", robot="tiago_dual", width=640, height=360,
                              hfov_deg=69.0, vfov_deg=42.0, height_m=1.20, tilt_deg=0.0),
}


def camera_preset(name: str) -> CameraSpec:
    try:
        return CAMERA_PRESETS[name]
    except KeyError:
        raise RimbenchError(f"unknown camera preset '{name}'; expected one of "
                            f"{', '.join(CAMERA_PRESETS)}") from None
