"""Scene import: a hand-built two-room apartment exported as GLB (y-up) and PLY (z-up).

The fixture is made here with trimesh primitives (not with the procedural generator): an
off-grid, raised floor slab, four outer walls, an interior wall with a 1 m doorway, a
ceiling plane and four labelled objects (two chairs, one of them a node hierarchy; a
non-convex extruded sofa; a toilet from primitives under a translated node).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from rimbench.errors import RimbenchError
from rimbench.scenes.convex import DecompositionParams
from rimbench.scenes.house import read_house, save_house, view_region
from rimbench.scenes.importer import import_scene

FAST = DecompositionParams(threshold=0.2, max_convex_hull=4, preprocess_resolution=20,
                           resolution=300)
OFFSET = np.array([0.37, -0.21, 0.30])      # fixture frame = imported frame + OFFSET
REACH = ((0.18, 0.88), (0.27, 1.10))
WALL_H, T = 2.5, 0.1
Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])   # z-up -> glTF y-up


def _box(lo, hi, rgba=None):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    if rgba is not None:
        mesh.visual.face_colors = rgba
    return mesh


def _cat(meshes, rgba=None):
    mesh = trimesh.util.concatenate(meshes)
    if rgba is not None:
        mesh.visual.face_colors = rgba
    return mesh


def _apartment():
    """(building meshes, {label id: (category, mesh or [meshes])}) in a z-up frame, floor z=0."""
    white, brown = [235, 235, 230, 255], [120, 80, 50, 255]
    floor = _box([-T, -T, -0.1], [8 + T, 5 + T, 0.0], brown)
    walls = _cat([_box([-T, -T, 0], [8 + T, 0, WALL_H]), _box([-T, 5, 0], [8 + T, 5 + T, WALL_H]),
                  _box([-T, 0, 0], [0, 5, WALL_H]), _box([8, 0, 0], [8 + T, 5, WALL_H]),
                  # interior wall x in [4, 4.1] with a doorway y in [2, 3], 2.1 m high
                  _box([4, 0, 0], [4 + T, 2, WALL_H]), _box([4, 3, 0], [4 + T, 5, WALL_H]),
                  _box([4, 2, 2.1], [4 + T, 3, WALL_H])], white)
    ceiling = trimesh.Trimesh([[0, 0, WALL_H], [8, 0, WALL_H], [8, 5, WALL_H], [0, 5, WALL_H]],
                              [[0, 2, 1], [0, 3, 2]], process=False)     # facing down
    ceiling.visual.face_colors = white

    def chair(x, y, rgba):
        legs = [_box([x + dx, y + dy, 0], [x + dx + 0.04, y + dy + 0.04, 0.45])
                for dx in (0, 0.41) for dy in (0, 0.41)]
        seat = _box([x, y, 0.45], [x + 0.45, y + 0.45, 0.5])
        back = _box([x, y + 0.40, 0.5], [x + 0.45, y + 0.45, 0.95])
        return _cat(legs, rgba), _cat([seat, back], rgba)

    # sofa: a side profile (seat + backrest) in (y, z), extruded 2 m along x
    profile = Polygon([(0, 0), (0.9, 0), (0.9, 0.85), (0.7, 0.85), (0.7, 0.45), (0, 0.45)])
    sofa = trimesh.creation.extrude_polygon(profile, 2.0)        # (px, py, e) = (y, z, x)
    sofa.vertices = sofa.vertices[:, [2, 0, 1]] + [5.5, 4.0, 0.0]
    sofa.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[0.2, 0.3, 0.8, 1.0]))
    bowl = trimesh.creation.cylinder(radius=0.2, height=0.4, sections=16)
    bowl.apply_translation([0, 0, 0.2])
    tank = _box([-0.2, 0.15, 0], [0.2, 0.35, 0.8])
    toilet = _cat([bowl, tank], [250, 250, 250, 255])
    return ({"floor": floor, "walls": walls, "ceiling": ceiling},
            {"chair_1": ("chair", chair(1.3, 0.8, [200, 30, 30, 255])),
             "chair_2": ("chair", chair(2.5, 4.0, [30, 160, 30, 255])),
             "sofa_0": ("sofa", sofa),
             "toilet_0": ("toilet", toilet)})


TOILET_AT = np.array([7.4, 0.6, 0.0])    # the toilet node's translation (fixture frame)
# rooms meet at the interior wall's centre line, so the doorway lies inside them
ROOMS = [{"room_id": 0, "room_type": "living_room", "polygon": [[0, 0], [4.05, 0], [4.05, 5], [0, 5]]},
         {"room_id": 1, "room_type": "bathroom", "polygon": [[4.05, 0], [8, 0], [8, 5], [4.05, 5]]}]
EXPECTED_ROOM = {"chair_1": 0, "chair_2": 0, "sofa_0": 1, "toilet_0": 1}


def _rooms_with_offset():
    return [{**r, "polygon": [[x + OFFSET[0], y + OFFSET[1]] for x, y in r["polygon"]]}
            for r in ROOMS]


def _expected_bounds(objects):
    """Label id -> world (min, max) in the imported frame (floor at z = 0)."""
    out = {}
    for name, (_, mesh) in objects.items():
        meshes = mesh if isinstance(mesh, tuple) else (mesh,)
        v = np.concatenate([m.vertices for m in meshes])
        if name == "toilet_0":
            v = v + TOILET_AT
        out[name] = (v.min(axis=0), v.max(axis=0))
    return out


def _to_file_frame(mesh, y_up: bool):
    mesh = mesh.copy()
    mesh.apply_translation(OFFSET)
    if y_up:
        mesh.vertices = mesh.vertices @ Y_UP.T
    return mesh


@pytest.fixture(scope="module")
def fixture_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("import")
    building, objects = _apartment()
    # -- GLB, y-up, nodes -------------------------------------------------------------------
    scene = trimesh.Scene()
    for name, mesh in building.items():
        scene.add_geometry(_to_file_frame(mesh, True), node_name=name, geom_name=name)
    for name, (_, mesh) in objects.items():
        if name == "chair_2":      # a group node with two child mesh nodes
            scene.graph.update(frame_to=name, frame_from=scene.graph.base_frame)
            for i, piece in enumerate(mesh):
                scene.add_geometry(_to_file_frame(piece, True), node_name=f"{name}_part{i}",
                                   geom_name=f"{name}_part{i}", parent_node_name=name)
        elif name == "toilet_0":   # geometry at the origin, placed by its node transform
            moved = mesh.copy()
            moved.vertices = moved.vertices @ Y_UP.T
            transform = trimesh.transformations.translation_matrix(Y_UP @ (TOILET_AT + OFFSET))
            scene.add_geometry(moved, node_name=name, geom_name=name, transform=transform)
        else:
            pieces = mesh if isinstance(mesh, tuple) else (mesh,)
            geometry = _cat([_to_file_frame(p, True) for p in pieces]) if len(pieces) > 1 else \
                _to_file_frame(pieces[0], True)
            scene.add_geometry(geometry, node_name=name, geom_name=name)
    glb = folder / "apartment.glb"
    glb.write_bytes(scene.export(file_type="glb"))
    glb_labels = {"up": "y", "scale": 1.0,
                  "instances": [{"id": n, "category": c, "node": n} for n, (c, _) in objects.items()],
                  "rooms": _rooms_with_offset()}
    (folder / "labels.json").write_text(json.dumps(glb_labels))
    # -- PLY, z-up, one mesh, face labels ----------------------------------------------------
    vertices, faces, colours, labels = [], [], [], {}
    count = 0

    def add(mesh, shift=np.zeros(3)):
        nonlocal count
        mesh = _to_file_frame(mesh, False)
        vertices.append(mesh.vertices + shift)
        faces.append(mesh.faces + sum(len(v) for v in vertices[:-1]))
        colours.append(np.asarray(mesh.visual.face_colors)[:, :4] if mesh.visual.kind == "face"
                       else np.tile([180, 180, 180, 255], (len(mesh.faces), 1)))
        count += len(mesh.faces)
        return list(range(count - len(mesh.faces), count))

    for mesh in building.values():
        add(mesh)
    for name, (category, mesh) in objects.items():
        pieces = mesh if isinstance(mesh, tuple) else (mesh,)
        ids = []
        for piece in pieces:
            ids += add(piece, TOILET_AT if name == "toilet_0" else np.zeros(3))
        labels[name] = (category, ids)
    whole = trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces),
                            face_colors=np.concatenate(colours), process=False)
    ply = folder / "apartment.ply"
    ply.write_bytes(whole.export(file_type="ply"))
    ply_labels = {"instances": [{"id": n, "category": c, "faces": f} for n, (c, f) in labels.items()],
                  "rooms": _rooms_with_offset()}
    (folder / "ply_labels.json").write_text(json.dumps(ply_labels))
    return {"folder": folder, "glb": glb, "labels": folder / "labels.json", "ply": ply,
            "ply_labels": folder / "ply_labels.json", "glb_labels": glb_labels,
            "expected": _expected_bounds(objects)}


@pytest.fixture(scope="module")
def house(fixture_files):
    return import_scene(fixture_files["glb"], fixture_files["labels"], params=FAST)


def _world(xy):
    """Fixture-frame (x, y) -> imported-frame (x, y)."""
    return np.asarray(xy, float) + OFFSET[:2]


def _check_objects(house, expected):
    assert sorted(o.kind for o in house.objects) == sorted(expected)
    for obj in house.objects:
        lo, hi = expected[obj.kind]
        assert np.allclose(obj.bbox_min, lo + [OFFSET[0], OFFSET[1], 0], atol=0.02), obj.kind
        assert np.allclose(obj.bbox_max, hi + [OFFSET[0], OFFSET[1], 0], atol=0.02), obj.kind
        assert obj.room_id == EXPECTED_ROOM[obj.kind], obj.kind
        fp = np.asarray(obj.footprint)
        assert fp.shape == (4, 2)
        signed = 0.5 * np.sum(fp[:, 0] * np.roll(fp[:, 1], -1) - np.roll(fp[:, 0], -1) * fp[:, 1])
        assert signed > 0                                    # counter-clockwise
        assert abs(signed - (hi[0] - lo[0]) * (hi[1] - lo[1])) < 0.05
        assert obj.geoms


def test_glb_import_metadata(house, fixture_files):
    assert house.source == "import" and house.seed is None
    assert house.scene_id.startswith("import/apartment-")
    assert house.categories() == ["chair", "sofa", "toilet"]
    assert len(house.goals("chair")) == 2
    assert [(r.room_id, r.room_type) for r in house.rooms] == [(0, "living_room"), (1, "bathroom")]
    assert abs(house.wall_height - WALL_H) < 0.01
    _check_objects(house, fixture_files["expected"])
    # the same inputs give the same scene id and content
    again = import_scene(fixture_files["glb"], fixture_files["labels"], params=FAST)
    assert again.scene_id == house.scene_id and again.content_hash == house.content_hash


def test_glb_model_colours_and_groups(house):
    import mujoco

    model = house.model
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
    sofa = next(o for o in house.objects if o.kind == "sofa_0")
    rgba = model.geom_rgba[names.index(sofa.geoms[0])]
    assert np.allclose(rgba, [0.2, 0.3, 0.8, 1.0], atol=0.02)          # PBR base colour
    chair = next(o for o in house.objects if o.kind == "chair_1")
    assert np.allclose(model.geom_rgba[names.index(chair.geoms[0])][:3], [200 / 255, 30 / 255, 30 / 255],
                       atol=0.02)                                         # face colours
    assert any(model.geom_group[g] == 2 for g in range(model.ngeom))      # ceiling group
    lookup = house.object_of_geom(model)
    assert set(lookup[lookup >= 0]) == {o.instance_id for o in house.objects}
    # visuals never collide; every object has collision pieces
    for g in range(model.ngeom):
        if names[g].split("_")[-1].startswith("v"):
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
    for obj in house.objects:
        assert any(n.startswith(f"obj{obj.instance_id:03d}_col") for n in names)


def test_glb_floor_collides(house):
    """Collision geometry (group 3 only) under the floor of both rooms, its top at z = 0."""
    import mujoco

    model = house.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    groups = np.zeros(6, dtype=np.uint8)
    groups[3] = 1
    geom = np.zeros(1, dtype=np.int32)
    for xy in ([2.0, 2.5], [6.0, 2.5], [4.05, 2.5], [0.5, 4.5]):
        start = np.r_[_world(xy), 1.0]
        distance = mujoco.mj_ray(model, data, start, np.array([0.0, 0, -1]), groups, 1, -1, geom)
        assert abs(distance - 1.0) < 0.01, xy
        assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(geom[0])).startswith("building_col")


def test_glb_navigability(house):
    grid = house.occupancy(0.88)

    def occupied(xy):
        r, c = grid.world_to_cell(_world(xy))
        return bool(grid.occupied[r, c])

    assert occupied([4.05, 1.0]) and occupied([4.05, 4.0]) and occupied([-0.05, 2.5])  # walls
    assert occupied([8.05, 2.5]) and occupied([6.0, 5.05])
    assert not occupied([2.0, 2.5]) and not occupied([6.0, 2.5])                        # floor
    assert not occupied([4.05, 2.5])                                                    # doorway
    assert not occupied([3.85, 1.0]) and not occupied([4.25, 1.0])                      # thin wall
    for radius, height in REACH:
        nav = house.navmesh(radius, height)
        # the largest component spans both rooms: they connect through the doorway
        assert nav.is_navigable(_world([2.0, 2.5])) and nav.is_navigable(_world([6.0, 2.5]))
        assert nav.is_navigable(_world([4.05, 2.5]))
        assert not nav.is_navigable(_world([9.0, 2.5]))                                 # outside
        for obj in house.objects:
            assert view_region(nav, obj.footprint).any(), (obj.kind, radius)


def test_ply_face_labels(fixture_files, house):
    ply = import_scene(fixture_files["ply"], fixture_files["ply_labels"], params=FAST)
    _check_objects(ply, fixture_files["expected"])
    assert ply.scene_id.startswith("import/apartment-") and ply.scene_id != house.scene_id
    nav = ply.navmesh(0.27, 1.10)
    assert nav.is_navigable(_world([2.0, 2.5])) and nav.is_navigable(_world([6.0, 2.5]))
    for obj in ply.objects:
        assert view_region(nav, obj.footprint).any(), obj.kind


def test_rotated_building_keeps_doorway(fixture_files, tmp_path):
    """Walls at 30 degrees to the voxel grid: box staircases, doorway still passable."""
    a = math.radians(30)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    mesh = trimesh.load(fixture_files["ply"], process=False)
    mesh.vertices = mesh.vertices @ rot.T
    path = tmp_path / "rotated.ply"
    path.write_bytes(mesh.export(file_type="ply"))
    labels = json.loads(fixture_files["ply_labels"].read_text())
    for room in labels["rooms"]:
        room["polygon"] = (np.asarray(room["polygon"]) @ rot[:2, :2].T).tolist()
    house = import_scene(path, _labels(tmp_path, labels), params=FAST)
    assert {o.kind: o.room_id for o in house.objects} == EXPECTED_ROOM
    for radius, height in REACH:
        nav = house.navmesh(radius, height)
        for xy in ([2.0, 2.5], [6.0, 2.5], [4.05, 2.5]):
            assert nav.is_navigable(rot[:2, :2] @ _world(xy)), (xy, radius)
        for obj in house.objects:
            assert view_region(nav, obj.footprint).any(), (obj.kind, radius)


def test_obj_groups_and_scale(fixture_files, tmp_path):
    """An OBJ in centimetres, one `o` group per node of the GLB (transforms baked in)."""
    source = trimesh.load(fixture_files["glb"], process=False)
    scene = trimesh.Scene()
    for node in source.graph.nodes_geometry:
        transform, geometry = source.graph[node]
        mesh = source.geometry[geometry].copy()
        mesh.apply_transform(transform)
        mesh.apply_scale(100.0)
        scene.add_geometry(mesh, node_name=node, geom_name=node)
    path = tmp_path / "apartment_cm.obj"
    path.write_text(scene.export(file_type="obj"))
    labels = {**fixture_files["glb_labels"], "scale": 0.01,
              "instances": [i for i in fixture_files["glb_labels"]["instances"] if i["id"] != "chair_2"]}
    house = import_scene(path, _labels(tmp_path, labels), params=FAST)
    expected = {k: v for k, v in fixture_files["expected"].items() if k != "chair_2"}
    _check_objects(house, expected)
    nav = house.navmesh(0.27, 1.10)
    assert nav.is_navigable(_world([2.0, 2.5])) and nav.is_navigable(_world([6.0, 2.5]))


def test_default_room_and_scene_id(fixture_files, tmp_path):
    labels = dict(fixture_files["glb_labels"])
    del labels["rooms"]
    labels["instances"] = labels["instances"][:1]
    path = tmp_path / "one_room.json"
    path.write_text(json.dumps(labels))
    house = import_scene(fixture_files["glb"], path, scene_id="import/mine", params=FAST)
    assert house.scene_id == "import/mine"
    (room,) = house.rooms
    poly = np.asarray(room.polygon)
    assert np.allclose(poly.min(axis=0), _world([-T, -T]), atol=0.01)
    assert np.allclose(poly.max(axis=0), _world([8 + T, 5 + T]), atol=0.01)
    assert house.objects[0].room_id == room.room_id


def test_save_read_round_trip(house, tmp_path):
    save_house(house, tmp_path / "house")
    back = read_house(tmp_path / "house")
    assert back.content_hash == house.content_hash
    assert back.source == "import" and back.seed is None and back.objects == house.objects
    assert back.model.ngeom == house.model.ngeom


# -- bad input --------------------------------------------------------------------------------
def _error(mesh, labels) -> str:
    with pytest.raises(RimbenchError) as info:
        import_scene(mesh, labels, params=FAST)
    message = str(info.value)
    assert "\n" not in message
    return message


def _labels(tmp_path, document, name="labels.json"):
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


def test_bad_mesh_files(fixture_files, tmp_path):
    good = fixture_files["labels"]
    fake = tmp_path / "fake.glb"
    fake.write_text("this is not a mesh\n")
    assert "fake.glb" in _error(fake, good)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    assert "empty.obj" in _error(empty, _labels(tmp_path, {"instances": []}))
    points = tmp_path / "points.ply"
    points.write_bytes(trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(file_type="ply"))
    assert "points.ply" in _error(points, _labels(tmp_path, {"instances": []}))
    other = tmp_path / "scene.fbx"
    other.write_bytes(b"x")
    message = _error(other, good)
    assert "scene.fbx" in message and ".glb" in message
    assert "missing.glb" in _error(tmp_path / "missing.glb", good)


def test_bad_labels(fixture_files, tmp_path):
    glb, ply = fixture_files["glb"], fixture_files["ply"]
    base = fixture_files["glb_labels"]

    def with_instances(instances, **extra):
        return {**base, "instances": instances, **extra}

    assert "labels.json" in _error(glb, _labels(tmp_path, "{not json"))
    assert "'instances'" in _error(glb, _labels(tmp_path, {"up": "y"}))
    assert "'category'" in _error(glb, _labels(tmp_path, with_instances([{"id": "a", "node": "sofa_0"}])))
    message = _error(glb, _labels(tmp_path, with_instances([{"id": "chair_9", "category": "chair",
                                                             "node": "chair_9"}])))
    assert message == "%s: instance 'chair_9' names node 'chair_9' which is not in apartment.glb" % (
        tmp_path / "labels.json")
    message = _error(glb, _labels(tmp_path, with_instances([{"id": "s", "category": "spaceship",
                                                             "node": "sofa_0"}])))
    assert "'s'" in message and "spaceship" in message
    message = _error(glb, _labels(tmp_path, with_instances([{"id": "a", "category": "sofa", "node": "sofa_0"},
                                                            {"id": "a", "category": "chair", "node": "chair_1"}])))
    assert "'a'" in message and "duplicate" in message
    message = _error(glb, _labels(tmp_path, with_instances([{"id": "a", "category": "sofa", "node": "sofa_0"},
                                                            {"id": "b", "category": "sofa", "node": "sofa_0"}])))
    assert "'b'" in message and "'a'" in message
    message = _error(ply, _labels(tmp_path, {"instances": [{"id": "x", "category": "sofa",
                                                            "faces": [0, 10 ** 7]}]}))
    assert "'x'" in message and "10000000" in message and "apartment.ply" in message
    assert "'up'" in _error(glb, _labels(tmp_path, with_instances([], up="x")))
    assert "'scale'" in _error(glb, _labels(tmp_path, with_instances([], scale=-1)))
    assert "'rooms'" in _error(glb, _labels(tmp_path, with_instances([], rooms={})))
    assert "'colour'" in _error(glb, _labels(tmp_path, with_instances([], colour=1)))
