"""Geom groups and contact bits shared by robots and scenes (one place for these numbers).

MuJoCo collides two geoms when (contype_a & conaffinity_b) or (contype_b & conaffinity_a).
Robot geoms touch the world but not each other (self-collision is irrelevant to navigation
and would make tucked arms fight the torso); world geoms touch robots and each other.
"""

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3

# Rendered by default (MuJoCo shows groups 0-2): world visuals in 0, robot visuals in 1.
WORLD_VISUAL_GROUP = 0
ROBOT_VISUAL_GROUP = 1
# Hidden collision-only geometry.
COLLISION_GROUP = 3

# The velocity base's own model (sim/base.py): the house's static collision geoms touch only
# the base's footprint hull. Static-static pairs never collide (MuJoCo skips two geoms that
# are both welded to the world).
BASE_STATIC_CONTYPE, BASE_STATIC_CONAFFINITY = 1, 0
BASE_HULL_CONTYPE, BASE_HULL_CONAFFINITY = 0, 1
