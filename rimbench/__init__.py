"""rimbench: object-goal navigation on MuJoCo with the TIAGo++ robot and the RIM policy."""

from rimbench.sim.gl import select_backend as _select_backend

# Must run before anything imports mujoco or dm_control (they read MUJOCO_GL on import).
GL_BACKEND = _select_backend()

__version__ = "0.1.0"

ENV_ID = "rimbench/ObjectNav-v0"
# the velocity base with a Box action (forward m/s, yaw rad/s, stop): docs/velocity-base.md
CONTINUOUS_ENV_ID = "rimbench/ObjectNavContinuous-v0"


def _register_envs() -> None:
    """`import rimbench` registers the env, so gymnasium.make(ENV_ID) works after it, and
    gymnasium.make("rimbench:rimbench/ObjectNav-v0") works without it (gymnasium imports
    the module named before the colon). The env module itself loads at make time."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="rimbench.tasks.env:make")
    if CONTINUOUS_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=CONTINUOUS_ENV_ID, entry_point="rimbench.tasks.env:make_continuous")


_register_envs()
