"""Off-screen RGB-D rendering: one mjr_render + one mjr_readPixels gives RGB and depth.

mujoco.Renderer renders once per buffer kind; reading both buffers after a single render
halves the cost on a software rasteriser (reference card §5). Depth is the z-buffer,
linearised with the model's near/far planes into metres along the optical axis (what
Habitat's depth sensor reports), then clipped to the camera's range.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

import rimbench  # noqa: F401  (selects the GL backend before mujoco creates a context)
from rimbench.errors import RimbenchError
from rimbench.sim.gl import INSTALL_HINT
from rimbench.sim.noise import D435DepthNoise


def one_render_thread() -> None:
    """In a worker process beside others, before its first GL context: one llvmpipe render
    thread, unless the user set LP_NUM_THREADS. Mesa's default is a thread per core, so two
    workers on two cores oversubscribe them: two fbe eval workers ran 1.46x one worker, and
    1.77x with one thread each (docs/scale-out.md)."""
    os.environ.setdefault("LP_NUM_THREADS", "1")


# MuJoCo >= 3.3 can store reversed-Z depth (1 at the near plane, 0 at the far plane),
# which keeps float precision at long range.
_REVERSED_Z = hasattr(mujoco, "mjtDepthMap")
# The renderer whose GL context is current; making a context current costs about as much as
# rendering a small frame on llvmpipe, so it is only done when switching renderers.
_current: "Renderer | None" = None


@dataclass
class Frame:
    rgb: np.ndarray                      # (H, W, 3) uint8
    depth: np.ndarray | None = None      # (H, W) float32 metres
    segmentation: np.ndarray | None = None   # (H, W) int32 geom id, -1 for background


def _gl_context(width: int, height: int):
    try:
        context = mujoco.GLContext(width, height)
        context.make_current()
    except Exception as exc:
        raise RimbenchError(f"cannot create an off-screen OpenGL context "
                            f"(MUJOCO_GL={rimbench.GL_BACKEND or 'unset'}): {exc}; "
                            f"{INSTALL_HINT}") from None
    return context


# Geoms outside a model camera's view are moved to this group (hidden by MjvOption's
# defaults) while the scene is built, then put back.
_CULLED_GROUP = 5
# Frustum slack: culling only has to be conservative (a kept geom costs time, a dropped
# visible one would change the picture).
_FRUSTUM_MARGIN = 1.15


class Renderer:
    """Renders one model's cameras at a fixed size; reuse it, contexts are costly to create.

    For a model camera, geoms whose bounding sphere lies outside the camera's view frustum are
    left out of the scene (view-frustum culling): the picture is the same (no shadows or
    reflections could show them) and a furnished house renders about twice as fast on a
    software rasteriser, where every drawn geom costs. `cull=False` draws everything.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 20000,
                 cull: bool = True):
        self.model, self.width, self.height = model, width, height
        self.cull = bool(cull)
        self._groups = model.geom_group.copy()
        self._always = model.geom_rbound <= 0          # planes (infinite) are always drawn
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        global _current
        self._gl = _gl_context(width, height)
        _current = self
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        # Reflective floors make MuJoCo draw the scene again per mirror: on a software
        # rasteriser that halves the frame rate of a furnished house, for a faint sheen.
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        if _REVERSED_Z:
            self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._option = mujoco.MjvOption()
        self._option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)
        extent = model.stat.extent
        self._near = np.float32(model.vis.map.znear * extent)
        self._far = np.float32(model.vis.map.zfar * extent)

    def make_current(self) -> None:
        global _current
        if _current is not self:
            self._gl.make_current()
            _current = self

    def camera(self, camera: int | str | mujoco.MjvCamera) -> mujoco.MjvCamera:
        if isinstance(camera, mujoco.MjvCamera):
            return camera
        camera_id = (camera if isinstance(camera, int) else
                     mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera))
        if camera_id < 0 or camera_id >= self.model.ncam:
            raise RimbenchError(f"no camera {camera!r} in the model")
        view = mujoco.MjvCamera()
        view.type = mujoco.mjtCamera.mjCAMERA_FIXED
        view.fixedcamid = camera_id
        return view

    def linearize(self, zbuffer: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Metric depth (m) from MuJoCo's depth buffer values (in place into `out` if given)."""
        near, far = self._near, self._far
        out = np.empty(zbuffer.shape, np.float32) if out is None else out
        if _REVERSED_Z:  # 1 at near, 0 at far: depth = near*far / (z*(far-near) + near)
            np.multiply(zbuffer, far - near, out=out)
            out += near
            np.divide(near * far, out, out=out)
        else:  # 0 at near, 1 at far
            np.multiply(zbuffer, np.float32(1.0) - near / far, out=out)
            np.subtract(np.float32(1.0), out, out=out)
            np.divide(near, out, out=out)
        return out

    def render(self, data: mujoco.MjData, camera, *, depth: bool = True,
               depth_range: tuple[float, float] | None = None,
               noise: D435DepthNoise | None = None, rng: np.random.Generator | None = None,
               segmentation: bool = False) -> Frame:
        """RGB and (optionally) metric depth from one pass; segmentation costs a second pass."""
        self.make_current()
        view = self.camera(camera)
        culled = self.cull and view.type == mujoco.mjtCamera.mjCAMERA_FIXED
        if culled:
            self.model.geom_group[:] = np.where(self._in_view(data, view.fixedcamid), self._groups,
                                                _CULLED_GROUP)
        try:
            mujoco.mjv_updateScene(self.model, data, self._option, None, view,
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        finally:
            if culled:
                self.model.geom_group[:] = self._groups
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._zbuf if depth else None, self._rect, self._context)
        frame = Frame(rgb=self._rgb[::-1].copy())  # OpenGL rows run bottom-up
        if depth:
            metres = self.linearize(self._zbuf[::-1])
            if noise is not None:
                if rng is None:
                    raise ValueError("a depth noise model needs an rng")
                metres = noise.apply(metres, rng)
                if depth_range is not None:  # holes (0) stay holes
                    np.clip(metres, depth_range[0], depth_range[1], out=metres, where=metres > 0)
            elif depth_range is not None:
                np.clip(metres, depth_range[0], depth_range[1], out=metres)
            frame.depth = metres
        if segmentation:
            frame.segmentation = self._segmentation()
        return frame

    def _in_view(self, data: mujoco.MjData, camera_id: int) -> np.ndarray:
        """Per geom: may its bounding sphere intersect the camera's view frustum?"""
        m = self.model
        rel = data.geom_xpos - data.cam_xpos[camera_id]
        axes = data.cam_xmat[camera_id].reshape(3, 3)       # columns: right, up, backward
        x, y, z = rel @ axes[:, 0], rel @ axes[:, 1], -(rel @ axes[:, 2])
        if m.cam_sensorsize[camera_id].any():
            fx, fy = m.cam_intrinsic[camera_id, :2]
            cx, cy = np.abs(m.cam_intrinsic[camera_id, 2:4])
            tan_x = (m.cam_sensorsize[camera_id, 0] / 2 + cx) / fx
            tan_y = (m.cam_sensorsize[camera_id, 1] / 2 + cy) / fy
        else:
            tan_y = np.tan(np.radians(m.cam_fovy[camera_id]) / 2)
            tan_x = tan_y * self.width / self.height
        tan_x, tan_y = tan_x * _FRUSTUM_MARGIN, tan_y * _FRUSTUM_MARGIN
        r = m.geom_rbound
        sx, sy = np.sqrt(1 + tan_x ** 2), np.sqrt(1 + tan_y ** 2)
        inside = ((z >= -r) & (np.abs(x) - z * tan_x <= r * sx)
                  & (np.abs(y) - z * tan_y <= r * sy))
        return inside | self._always

    def _segmentation(self) -> np.ndarray:
        scene = self._scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(self._rect, scene, self._context)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        finally:
            scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
            scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        ids = (self._rgb[::-1, :, 0].astype(np.int32) + self._rgb[::-1, :, 1].astype(np.int32) * 256
               + self._rgb[::-1, :, 2].astype(np.int32) * 65536)
        # Segment id k+1 marks the k-th scene geom; 0 is background.
        lookup = np.full(scene.ngeom + 1, -1, dtype=np.int32)
        for k in range(scene.ngeom):
            geom = scene.geoms[k]
            if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lookup[geom.segid + 1] = geom.objid
        return lookup[np.clip(ids, 0, scene.ngeom)]

    def close(self) -> None:
        global _current
        if _current is self:
            _current = None
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
