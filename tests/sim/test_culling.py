"""View-frustum culling leaves the picture exactly as drawing everything would."""

from __future__ import annotations

import numpy as np

from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.house import load_house
from rimbench.sim.render import Renderer
from rimbench.sim.world import World
from rimbench.tasks.benchmark import get_benchmark


def test_culled_frames_equal_full_frames_in_a_house():
    bench = get_benchmark("objectnav-tiago")
    camera = bench.camera()
    embodiment = get_embodiment(bench.robot)
    house = load_house(0)
    world = World(camera, embodiment=embodiment, scene=house.mjcf_model())
    nav = house.navmesh(embodiment.radius, embodiment.height)
    rng = np.random.default_rng(0)
    culled = Renderer(world.model, camera.width, camera.height, cull=True)
    full = Renderer(world.model, camera.width, camera.height, cull=False)
    groups = world.model.geom_group.copy()
    kept = []
    for (x, y), yaw in zip(nav.sample(rng, 12), rng.uniform(-np.pi, np.pi, 12)):
        world.set_base_pose(float(x), float(y), float(yaw))
        a = culled.render(world.data, world.camera_id, segmentation=True)
        b = full.render(world.data, world.camera_id, segmentation=True)
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.segmentation, b.segmentation)
        kept.append(culled._in_view(world.data, world.camera_id).mean())
    assert np.array_equal(world.model.geom_group, groups)      # groups restored
    assert np.mean(kept) < 0.6                                  # culling does cull
    culled.close()
    full.close()
