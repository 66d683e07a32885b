"""A plain walled room: the scene for robot views and camera checks before houses exist."""

from __future__ import annotations

from dm_control import mjcf

from rimbench.sim.contact import WORLD_CONAFFINITY, WORLD_CONTYPE, WORLD_VISUAL_GROUP


def empty_room(size: float = 8.0, wall_height: float = 2.7, wall_thickness: float = 0.12
               ) -> mjcf.RootElement:
    """A size x size room centred on the origin, with a checker floor and four walls."""
    root = mjcf.RootElement(model="empty_room")
    root.asset.add("texture", name="floor", type="2d", builtin="checker", width=256, height=256,
                   rgb1=[0.62, 0.56, 0.48], rgb2=[0.52, 0.46, 0.38])
    root.asset.add("material", name="floor", texture="floor", texrepeat=[size, size])
    root.asset.add("material", name="wall", rgba=[0.85, 0.84, 0.8, 1.0])
    common = dict(contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, group=WORLD_VISUAL_GROUP)
    root.worldbody.add("geom", name="floor", type="plane", size=[size / 2, size / 2, 0.1],
                       material="floor", **common)
    half, t = size / 2, wall_thickness / 2
    for name, pos, half_size in (("wall_n", (0, half + t, wall_height / 2), (half + 2 * t, t, wall_height / 2)),
                                 ("wall_s", (0, -half - t, wall_height / 2), (half + 2 * t, t, wall_height / 2)),
                                 ("wall_e", (half + t, 0, wall_height / 2), (t, half, wall_height / 2)),
                                 ("wall_w", (-half - t, 0, wall_height / 2), (t, half, wall_height / 2))):
        root.worldbody.add("geom", name=name, type="box", pos=pos, size=half_size, material="wall",
                           **common)
    root.worldbody.add("geom", name="ceiling", type="box", pos=(0, 0, wall_height + t),
                       size=(half + 2 * t, half + 2 * t, t), material="wall", **common)
    root.worldbody.add("light", name="ceiling_light", pos=[0, 0, wall_height - 0.1], dir=[0, 0, -1],
                       directional=False, diffuse=[0.7, 0.7, 0.7], castshadow=False,
                       attenuation=[1, 0, 0])
    return root
