"""Assembled houses: deterministic bytes, reachable labelled objects, no interpenetration."""

import mujoco
import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.scenes.house import (HouseConfig, generate_house, load_house, read_house,
                                   save_house, view_region)
from rimbench.scenes.splits import split_seeds

EMBODIMENTS = HouseConfig().reach


def test_same_seed_same_bytes_and_hash():
    a, b = generate_house(11), generate_house(11)
    assert a.content_hash == b.content_hash
    assert a.xml == b.xml and a.assets == b.assets
    assert generate_house(12).content_hash != a.content_hash


def test_save_and_read_round_trip_and_damage_is_reported(tmp_path):
    house = generate_house(11)
    save_house(house, tmp_path / "h")
    again = read_house(tmp_path / "h")
    assert again.content_hash == house.content_hash
    # the very floats: episode goal centres are object boxes' midpoints rounded to 0.1 mm,
    # so a cached house must give the built one's (it once stored them rounded to 1e-6)
    assert again.objects == house.objects and again.rooms == house.rooms
    (tmp_path / "h" / "scene.xml").write_text(house.xml.replace("wall", "wali", 1))
    with pytest.raises(RimbenchError, match="content hash mismatch"):
        read_house(tmp_path / "h")
    assert not list(tmp_path.glob(".h.*"))   # no temp folders left behind


def test_bad_seed_is_one_line():
    with pytest.raises(RimbenchError, match="non-negative integer"):
        generate_house(-3)


@pytest.mark.slow
def test_every_room_and_labelled_object_of_the_val_split_is_reachable_by_both_robots():
    categories = set()
    for seed in split_seeds("val"):
        house = load_house(seed)
        assert house.objects, seed
        for name, radius, height in EMBODIMENTS:
            nav = house.navmesh(radius, height)
            for room in house.rooms:   # every room can be entered
                assert (nav.navigable & house.room_mask(nav.grid, room)).any(), (seed, name, room)
            for obj in house.objects:
                if obj.category is not None:
                    assert view_region(nav, obj.footprint).any(), (seed, name, obj.kind)
        categories |= {o.category for o in house.objects if o.category}
    # A 20-house split already shows most of the 21 categories.
    assert len(categories) >= 17, sorted(set(MP3D_CATEGORIES) - categories)


@pytest.mark.parametrize("seed", [0, 5])
def test_no_interpenetration_between_objects(seed):
    house = load_house(seed)
    model = house.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    owner = house.object_of_geom(model)
    collision = [g for g in range(model.ngeom) if model.geom_contype[g] and owner[g] >= 0]
    # Supported objects (a cushion on a sofa) may touch their support, nothing may sink in.
    fromto = np.zeros(6)
    worst = 0.0
    for i, g1 in enumerate(collision):
        for g2 in collision[i + 1:]:
            if owner[g1] == owner[g2]:
                continue
            gap = np.linalg.norm(data.geom_xpos[g1] - data.geom_xpos[g2])
            if gap > model.geom_rbound[g1] + model.geom_rbound[g2]:
                continue
            distance = mujoco.mj_geomDistance(model, data, g1, g2, 0.05, fromto)
            worst = min(worst, distance)
    assert worst > -0.02, f"objects interpenetrate by {-worst:.3f} m"


def test_walls_and_objects_are_obstacles_and_the_floor_is_not():
    house = load_house(0)
    grid = house.occupancy(1.10)
    nav = house.navmesh(0.27, 1.10)
    assert 0.1 < grid.occupied.mean() < 0.8
    for obj in house.objects:
        if obj.category in ("bed", "sofa", "counter") and obj.bbox_min[2] < 0.05:
            centre = (np.asarray(obj.bbox_min[:2]) + np.asarray(obj.bbox_max[:2])) / 2
            assert not nav.is_navigable(centre)
    assert nav.area > 5.0
