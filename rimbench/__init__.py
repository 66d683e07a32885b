"""rimbench: object-goal navigation on MuJoCo with the TIAGo++ robot and the RIM policy."""

from rimbench.sim.gl import select_backend as _select_backend

# Must run before anything imports mujoco or dm_control (they read MUJOCO_GL on import).
GL_BACKEND = _select_backend()

__version__ = "0.1.0"
