"""Houses: a floor plan and its furniture as one MuJoCo scene plus the metadata tasks need.

    seed -> generate_floorplan -> place_furniture -> House (mjcf scene + rooms + objects)
         -> per embodiment: occupancy grid -> navigation mesh (inflated by the robot radius)

Every labelled object must be reachable by every shipped embodiment: an object with no
navigable cell within 1 m of its footprint (Habitat's view-point radius) is removed, with
what stands on it, and the house is rebuilt. A house is identified by its seed and the
generator version; `content_hash` covers the MJCF, its mesh assets and the metadata, so the
same seed and version give the same hash on any machine, and episode sets can record it.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import mujoco
import numpy as np
from dm_control import mjcf
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

import rimbench  # noqa: F401  (GL backend before mujoco users)
from rimbench.errors import RimbenchError
from rimbench.resources import cache_dir
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes import exact
from rimbench.scenes.assets import Asset, make_asset
from rimbench.scenes.floorplan import MATERIALS, FloorPlan, FloorPlanConfig, generate_floorplan
from rimbench.scenes.navigability import (NavigationMesh, OccupancyGrid, navigation_mesh,
                                          occupancy_from_model)
from rimbench.scenes.placement import PlacedObject, PlacementConfig, place_furniture
from rimbench.sim.contact import (COLLISION_GROUP, WORLD_CONAFFINITY, WORLD_CONTYPE,
                                  WORLD_VISUAL_GROUP)

GENERATOR_VERSION = "1"
SCENE_NAME = "house"         # the scene's mjcf model name: its namespace inside a World
VIEW_RADIUS = 1.0            # m from an object's footprint: Habitat's view-point radius
GRID_RESOLUTION = 0.05       # m per navigability cell
MIN_PASSAGE = 0.1            # m: narrower free bands for the robot's centre are closed
FLOOR_BAND = 0.05            # obstacles are what reaches between this height and the robot's
CEILING_GROUP = 2            # rendered; hidden in top-down views
DOOR_RGBA = (0.55, 0.38, 0.22, 1.0)


REACH_ROBOTS = ("habitat_agent", "tiago_dual")   # the shipped embodiments houses are built for


@functools.cache
def shipped_reach() -> tuple[tuple[str, float, float], ...]:
    """(name, radius, height) of each of REACH_ROBOTS, from its embodiment.toml."""
    return tuple((e.name, e.radius, e.height) for e in map(get_embodiment, REACH_ROBOTS))


@dataclass(frozen=True)
class HouseConfig:
    floorplan: FloorPlanConfig = field(default_factory=FloorPlanConfig)
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    # Embodiments every labelled object must be reachable by: (name, radius, height).
    reach: tuple[tuple[str, float, float], ...] = field(default_factory=lambda: shipped_reach())


@dataclass(frozen=True)
class ObjectInstance:
    instance_id: int
    category: str | None          # MP3D category; None for unlabeled clutter
    kind: str
    variant: int
    room_id: int | None
    position: tuple[float, float, float]
    yaw: float
    bbox_min: tuple[float, float, float]   # world axis-aligned box of the visual geometry
    bbox_max: tuple[float, float, float]
    footprint: tuple[tuple[float, float], ...]   # oriented footprint corners (world)
    geoms: tuple[str, ...]        # visual geom names in the scene (what segmentation shows)


@dataclass(frozen=True)
class RoomInfo:
    room_id: int
    room_type: str
    polygon: tuple[tuple[float, float], ...]


class House:
    """A built house: the scene as an mjcf model and its metadata."""

    def __init__(self, scene_id: str, seed: int | None, rooms: tuple[RoomInfo, ...],
                 objects: tuple[ObjectInstance, ...], xml: str, assets: dict[str, bytes],
                 wall_height: float, source: str = "procedural"):
        self.scene_id, self.seed, self.rooms, self.objects = scene_id, seed, rooms, objects
        self.xml, self.assets, self.wall_height, self.source = xml, assets, wall_height, source
        self._grids: dict[float, OccupancyGrid] = {}
        self._navmeshes: dict[tuple[float, float], NavigationMesh] = {}

    # -- identity --------------------------------------------------------------------------
    def metadata(self) -> dict:
        return {"scene_id": self.scene_id, "seed": self.seed, "source": self.source,
                "generator_version": GENERATOR_VERSION, "wall_height": self.wall_height,
                "rooms": [asdict(r) for r in self.rooms],
                "objects": [asdict(o) for o in self.objects]}

    @cached_property
    def content_hash(self) -> str:
        h = hashlib.sha256()
        h.update(self.xml.encode())
        for name in sorted(self.assets):
            h.update(name.encode())
            h.update(hashlib.sha256(self.assets[name]).digest())
        h.update(json.dumps(_jsonable(self.metadata()), sort_keys=True).encode())
        return h.hexdigest()

    # -- MuJoCo --------------------------------------------------------------------------
    def mjcf_model(self) -> mjcf.RootElement:
        """A fresh, attachable copy of the scene (attach it into a World)."""
        return mjcf.from_xml_string(self.xml, assets=self.assets)

    @cached_property
    def model(self) -> mujoco.MjModel:
        """The house alone, compiled (for navigability and inspection)."""
        return mujoco.MjModel.from_xml_string(self.xml, self.assets)

    def object_of_geom(self, model: mujoco.MjModel, attached: bool = False) -> np.ndarray:
        """geom id -> instance id (-1 for the building) for this house's own model, or for a
        World it is attached to (its names then carry the SCENE_NAME namespace).

        Every geom of an object's body counts, its visual parts and its collision pieces.
        """
        prefix = f"{SCENE_NAME}/" if attached else ""
        body_owner = np.full(model.nbody, -1, dtype=np.int32)
        for obj in self.objects:
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, prefix + obj.geoms[0])
            if geom >= 0 and model.geom_bodyid[geom] > 0:
                body_owner[model.geom_bodyid[geom]] = obj.instance_id
        return body_owner[model.geom_bodyid]

    # -- navigability --------------------------------------------------------------------
    def occupancy(self, height: float) -> OccupancyGrid:
        """Obstacles between FLOOR_BAND and `height` above the floor."""
        key = round(height, 3)
        if key not in self._grids:
            self._grids[key] = occupancy_from_model(self.model, (FLOOR_BAND, height),
                                                    resolution=GRID_RESOLUTION)
        return self._grids[key]

    def navmesh(self, radius: float, height: float) -> NavigationMesh:
        """Navigable space of a robot of this radius and height inside the rooms: the largest
        connected region (the outside of the house is never navigable).

        Slivers narrower than MIN_PASSAGE for the robot's centre are removed: an agent that
        moves in 0.25 m steps and 30 deg turns threads them only by chance, and a geodesic
        distance through them would understate how far the goal really is.
        """
        key = (round(radius, 3), round(height, 3))
        if key not in self._navmeshes:
            self._navmeshes[key] = self._navigable(self.occupancy(height), radius)
        return self._navmeshes[key]

    def _free(self, grid: OccupancyGrid, radius: float) -> np.ndarray:
        """Cells the robot's centre may occupy: inside the rooms, slivers removed."""
        nav = navigation_mesh(grid, radius)
        cells = max(1, round(MIN_PASSAGE / 2 / grid.resolution))
        disk = np.hypot(*np.mgrid[-cells:cells + 1, -cells:cells + 1]) <= cells
        return ndimage.binary_opening(nav.navigable & self._inside(grid), structure=disk)

    def _navigable(self, grid: OccupancyGrid, radius: float) -> NavigationMesh:
        return NavigationMesh(grid=grid, radius=radius,
                              navigable=self._free(grid, radius)).largest_component()

    def room_mask(self, grid: OccupancyGrid, room: RoomInfo) -> np.ndarray:
        mask = np.zeros(grid.occupied.shape, dtype=np.uint8)
        poly = (np.asarray(room.polygon) - np.asarray(grid.origin)) / grid.resolution - 0.5
        cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
        return mask.astype(bool)

    def _inside(self, grid: OccupancyGrid) -> np.ndarray:
        """Cells whose centre lies in some room polygon."""
        inside = np.zeros(grid.occupied.shape, dtype=bool)
        for room in self.rooms:
            inside |= self.room_mask(grid, room)
        return inside

    def goals(self, category: str) -> list[ObjectInstance]:
        return [o for o in self.objects if o.category == category]

    def categories(self) -> list[str]:
        return sorted({o.category for o in self.objects if o.category is not None})


def view_region(nav: NavigationMesh, footprint, radius: float = VIEW_RADIUS) -> np.ndarray:
    """Boolean mask of navigable cells whose centre is within `radius` of a footprint polygon."""
    grid = nav.grid
    rows, cols = grid.occupied.shape
    poly = np.asarray(footprint, dtype=float)
    lo = poly.min(axis=0) - radius
    hi = poly.max(axis=0) + radius
    r0, c0 = (int(np.asarray(v).ravel()[0]) for v in grid.world_to_cell(lo))
    r1, c1 = (int(np.asarray(v).ravel()[0]) for v in grid.world_to_cell(hi))
    r0, c0 = max(r0, 0), max(c0, 0)
    r1, c1 = min(r1 + 1, rows), min(c1 + 1, cols)
    mask = np.zeros((rows, cols), dtype=bool)
    if r0 >= r1 or c0 >= c1:
        return mask
    rr, cc = np.mgrid[r0:r1, c0:c1]
    centres = grid.cell_to_world((rr.ravel(), cc.ravel()))
    distance = _distance_to_polygon(centres, poly)
    window = (distance <= radius).reshape(rr.shape) & nav.navigable[r0:r1, c0:c1]
    mask[r0:r1, c0:c1] = window
    return mask


def _distance_to_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Euclidean distance from points (n, 2) to a convex polygon (0 inside)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", points[:, None, :] - a[None], ab) /
                np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-12), 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    distance = np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)
    cross = ab[None, :, 0] * (points[:, None, 1] - a[None, :, 1]) - \
        ab[None, :, 1] * (points[:, None, 0] - a[None, :, 0])
    inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
    distance[inside] = 0.0
    return distance


def _jsonable(value, digits: int | None = 6):
    """JSON-ready metadata: floats rounded to `digits` for the content hash, or exact (None)
    for house.json, so that a cached house reads back the very floats it was built with
    (rounded object boxes moved goal centres that sit on a 0.1 mm rounding edge)."""
    if isinstance(value, dict):
        return {k: _jsonable(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, digits) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if digits is None else round(float(value), digits)
    if isinstance(value, np.integer):
        return int(value)
    return value


# -- building the scene ---------------------------------------------------------------------
def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _add_material(root: mjcf.RootElement, name: str) -> None:
    if root.asset.find("material", name) is not None:
        return
    spec = MATERIALS[name]
    texture = dict(spec["texture"])
    root.asset.add("texture", name=name, type="2d", **texture)
    root.asset.add("material", name=name, texture=name, rgba=spec["rgba"],
                   texrepeat=spec.get("texrepeat", [1, 1]), texuniform=spec.get("texuniform", False),
                   reflectance=spec.get("reflectance", 0.0))


def _mesh(root: mjcf.RootElement, name: str, mesh) -> str:
    root.asset.add("mesh", name=name,
                   file=mjcf.Asset(contents=exact.stl_bytes(mesh), extension=".stl"))
    return name


def _add_object(root: mjcf.RootElement, obj: PlacedObject, asset: Asset) -> ObjectInstance:
    prefix = f"obj{obj.instance_id:03d}"
    body = root.worldbody.add("body", name=prefix, pos=list(obj.position), quat=_yaw_quat(obj.yaw))
    geoms = []
    for part in asset.parts:
        name = f"{prefix}_{part.name}"
        body.add("geom", name=name, type="mesh", mesh=_mesh(root, name, part.mesh),
                 rgba=list(part.rgba), group=WORLD_VISUAL_GROUP, contype=0, conaffinity=0)
        geoms.append(name)
    for i, piece in enumerate(asset.collision):
        name = f"{prefix}_col{i}"
        body.add("geom", name=name, type="mesh", mesh=_mesh(root, name, piece),
                 group=COLLISION_GROUP, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
                 rgba=[0.3, 0.8, 0.3, 0.3])
    corners = np.array([[x, y, z] for x in asset.bounds[:, 0] for y in asset.bounds[:, 1]
                        for z in asset.bounds[:, 2]])
    rotated = exact.affine(corners, exact.rotation(obj.yaw, (0, 0, 1), (0, 0, 0)))
    rotated = rotated + np.asarray(obj.position)
    return ObjectInstance(instance_id=obj.instance_id, category=obj.category, kind=obj.kind,
                          variant=obj.variant, room_id=obj.room_id,
                          position=tuple(float(v) for v in obj.position), yaw=float(obj.yaw),
                          bbox_min=tuple(float(v) for v in rotated.min(axis=0)),
                          bbox_max=tuple(float(v) for v in rotated.max(axis=0)),
                          footprint=tuple((float(x), float(y)) for x, y in obj.footprint),
                          geoms=tuple(geoms))


def _scene_mjcf(plan: FloorPlan, placed: tuple[PlacedObject, ...], model_name: str
                ) -> tuple[mjcf.RootElement, tuple[ObjectInstance, ...]]:
    root = mjcf.RootElement(model=model_name)
    world = dict(contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, group=WORLD_VISUAL_GROUP)
    for room in plan.rooms:
        for material in (room.floor_material, room.wall_material):
            _add_material(root, material)
        for i, (x0, y0, x1, y1) in enumerate(room.rects):
            centre = [(x0 + x1) / 2, (y0 + y1) / 2]
            half = [(x1 - x0) / 2, (y1 - y0) / 2]
            root.worldbody.add("geom", name=f"floor_{room.room_id}_{i}", type="box",
                               pos=centre + [-0.025], size=half + [0.025],
                               material=room.floor_material, **world)
            # Ceilings are seen by the robot but never touched: no collision.
            root.worldbody.add("geom", name=f"ceiling_{room.room_id}_{i}", type="box",
                               pos=centre + [plan.wall_height + 0.025], size=half + [0.025],
                               material="paint_white" if "paint_white" in MATERIALS else
                               room.wall_material, group=CEILING_GROUP, contype=0, conaffinity=0)
    _add_material(root, "paint_white")
    for i, wall in enumerate(plan.walls):
        _add_material(root, wall.material)
        root.worldbody.add("geom", name=f"wall_{i}", type="box", pos=list(wall.center),
                           size=list(wall.half_size), material=wall.material, **world)
    for i, opening in enumerate(plan.openings):
        if opening.leaf_center is not None:
            root.worldbody.add("geom", name=f"door_{i}", type="box", pos=list(opening.leaf_center),
                               size=list(opening.leaf_half_size), rgba=list(DOOR_RGBA), **world)
    for i, light in enumerate(plan.lights):
        root.worldbody.add("light", name=f"light_{i}", pos=list(light.position), dir=[0, 0, -1],
                           diffuse=[0.5, 0.5, 0.48], specular=[0.05, 0.05, 0.05],
                           attenuation=[0.6, 0.08, 0.0], castshadow=False)
    assets: dict[tuple, Asset] = {}
    objects = []
    for obj in placed:
        key = (obj.kind, obj.variant, obj.asset_seed)
        if key not in assets:
            assets[key] = make_asset(obj.kind, obj.variant, obj.asset_seed)
        objects.append(_add_object(root, obj, assets[key]))
    return root, tuple(objects)


def plain_xml(root: mjcf.RootElement) -> str:
    """The scene's XML without dm_control's root default class, so it parses back as is."""
    xml = root.to_xml_string(precision=8)
    xml = re.sub(r"\s*<default>\s*<default class=\"/\"/>\s*</default>", "", xml, count=1)
    return xml.replace(' class="/"', "")


def _unreachable(house: House, reach) -> set[int]:
    """Instance ids of labelled objects some embodiment cannot get within 1 m of."""
    bad: set[int] = set()
    for _, radius, height in reach:
        nav = house.navmesh(radius, height)
        for obj in house.objects:
            if obj.category is not None and not view_region(nav, obj.footprint).any():
                bad.add(obj.instance_id)
    return bad


def _cut_off_rooms(house: House, reach) -> list[tuple[float, float, RoomInfo]]:
    """(radius, height, room) for every room some embodiment cannot enter."""
    cut = []
    for _, radius, height in reach:
        nav = house.navmesh(radius, height)
        for room in house.rooms:
            if not (nav.navigable & house.room_mask(nav.grid, room)).any():
                cut.append((radius, height, room))
    return cut


def _blockers(house: House, radius: float, height: float, room: RoomInfo) -> set[int]:
    """Objects whose removal lets the robot into a cut-off room.

    Dijkstra over the building's navigable cells (no furniture) from the reachable region
    to the room, where a cell the furniture takes costs 1000 and a free one 1: the objects
    whose (slightly over-)inflated footprints cover the cheapest path's taken cells are the
    ones sealing the way.
    """
    grid = house.occupancy(height)
    owner = house.object_of_geom(house.model)
    band = (FLOOR_BAND, height)

    def occupied(include) -> np.ndarray:
        return occupancy_from_model(house.model, band, resolution=grid.resolution,
                                    bounds=grid.extent, include=include).occupied

    building = house._navigable(OccupancyGrid(grid.origin, grid.resolution,
                                              occupied(lambda g: owner[g] < 0)), radius)
    blocked = building.navigable & ~house._free(grid, radius)   # taken by furniture
    target = building.navigable & house.room_mask(grid, room)
    covers = {}
    for obj in house.objects:   # cells an object takes from the robot's centre
        if obj.bbox_min[2] >= height:
            continue
        footprint = occupied(lambda g, i=obj.instance_id: owner[g] == i)
        if footprint.any():
            # inflated a little beyond the radius, so slivers it leaves count as its own
            reach = radius + MIN_PASSAGE + grid.resolution
            distance = ndimage.distance_transform_edt(~footprint) * grid.resolution
            covers[obj.instance_id] = distance <= reach
    cost = np.where(building.navigable, np.where(blocked, 1000.0, 1.0), np.inf)
    rows, cols = cost.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    u = np.concatenate([index[:, :-1].ravel(), index[:, 1:].ravel(),
                        index[:-1, :].ravel(), index[1:, :].ravel()])
    v = np.concatenate([index[:, 1:].ravel(), index[:, :-1].ravel(),
                        index[1:, :].ravel(), index[:-1, :].ravel()])
    weight = cost.ravel()[v]
    keep = np.isfinite(weight) & np.isfinite(cost.ravel()[u])
    graph = csr_matrix((weight[keep], (u[keep], v[keep])), shape=(rows * cols, rows * cols))
    sources = index[house.navmesh(radius, height).navigable & building.navigable]
    if not len(sources) or not target.any():
        return set()
    distance, predecessors, _ = dijkstra(graph, indices=sources, min_only=True,
                                         return_predecessors=True)
    goal = index[target][np.argmin(distance[index[target]])]
    if not np.isfinite(distance[goal]):
        return set()
    blocking, node = set(), goal
    while node >= 0:
        r, c = divmod(int(node), cols)
        if blocked[r, c]:
            blocking |= {i for i, cover in covers.items() if cover[r, c]}
        node = predecessors[node]
    return blocking


def scene_id_for_seed(seed: int) -> str:
    return f"rimbench-v{GENERATOR_VERSION}/house_{seed:06d}"


def _house(seed: int, plan: FloorPlan, placed) -> House:
    root, objects = _scene_mjcf(plan, placed, SCENE_NAME)
    rooms = tuple(RoomInfo(r.room_id, r.room_type, tuple(map(tuple, r.polygon)))
                  for r in plan.rooms)
    return House(scene_id_for_seed(seed), seed, rooms, objects, plain_xml(root),
                 dict(root.get_assets()), float(plan.wall_height))


def _connected_floorplan(seed: int, config: HouseConfig, attempts: int = 8) -> FloorPlan:
    """The seed's floor plan, or the first of a fixed sequence of re-draws in which every
    room can be entered by every embodiment before any furniture is placed."""
    for attempt in range(attempts):
        plan_seed = seed if attempt == 0 else int(np.random.default_rng([seed, attempt]).integers(2**31))
        plan = generate_floorplan(plan_seed, config.floorplan)
        if not _cut_off_rooms(_house(seed, plan, ()), config.reach):
            return plan
    raise RimbenchError(f"house {seed}: no floor plan in {attempts} draws lets every robot "
                        f"into every room")


def generate_house(seed: int, config: HouseConfig = HouseConfig()) -> House:
    """Build the house of a seed (deterministic); no caching, see `load_house`."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise RimbenchError(f"house seed must be a non-negative integer, got {seed!r}")
    plan = _connected_floorplan(int(seed), config)
    placed = place_furniture(plan, int(seed), config.placement)
    removed: set[int] = set()
    for _ in range(12):
        kept = tuple(p for p in placed if p.instance_id not in removed
                     and p.support not in removed)
        house = _house(int(seed), plan, kept)
        # Every room must be enterable by every embodiment; furniture that seals a doorway
        # goes first, then labelled objects that still have no view point.
        cut = _cut_off_rooms(house, config.reach)
        if cut:
            radius, height, room = cut[0]
            blockers = _blockers(house, radius, height, room)
            if not blockers:
                raise RimbenchError(f"house {seed}: the {room.room_type} (room {room.room_id}) "
                                    f"cannot be entered by a robot of radius {radius} m")
            removed |= blockers
            continue
        bad = _unreachable(house, config.reach)
        if not bad:
            return house
        removed |= bad
    raise RimbenchError(f"house {seed}: rooms or objects stay unreachable after removing "
                        f"{len(removed)} objects")


# -- cache ----------------------------------------------------------------------------------
_GENERATOR_MODULES = ("floorplan", "placement", "assets", "priors", "convex", "exact", "house")


@functools.cache
def generator_fingerprint() -> str:
    """Hash of the generator's source: a code change never reuses houses cached before it."""
    h = hashlib.sha256()
    for name in _GENERATOR_MODULES:
        h.update((Path(__file__).parent / f"{name}.py").read_bytes())
    return h.hexdigest()[:12]


def house_dir(scene_id: str) -> Path:
    """Cache folder of a house: procedural ones are keyed by the generator's fingerprint."""
    if scene_id.startswith(f"rimbench-v{GENERATOR_VERSION}/"):
        return cache_dir() / "houses" / f"{scene_id}-{generator_fingerprint()}"
    return cache_dir() / "houses" / scene_id


def save_house(house: House, directory: Path) -> None:
    """Write scene.xml, assets/ and house.json into `directory`, atomically as a whole."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        (tmp / "assets").mkdir()
        (tmp / "scene.xml").write_text(house.xml)
        for name, data in house.assets.items():
            (tmp / "assets" / name).write_bytes(data)
        meta = house.metadata() | {"content_hash": house.content_hash}
        (tmp / "house.json").write_text(json.dumps(_jsonable(meta, None), indent=1, sort_keys=True))
        if directory.exists():
            shutil.rmtree(directory)
        os.replace(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_house(directory: Path) -> House:
    """Load a house saved by `save_house`; a damaged folder is a RimbenchError."""
    try:
        meta = json.loads((directory / "house.json").read_text())
        xml = (directory / "scene.xml").read_text()
        assets = {p.name: p.read_bytes() for p in (directory / "assets").iterdir()}
        rooms = tuple(RoomInfo(r["room_id"], r["room_type"], tuple(map(tuple, r["polygon"])))
                      for r in meta["rooms"])
        objects = tuple(ObjectInstance(**{**o, "position": tuple(o["position"]),
                                          "bbox_min": tuple(o["bbox_min"]),
                                          "bbox_max": tuple(o["bbox_max"]),
                                          "footprint": tuple(map(tuple, o["footprint"])),
                                          "geoms": tuple(o["geoms"])}) for o in meta["objects"])
        house = House(meta["scene_id"], meta["seed"], rooms, objects, xml, assets,
                      meta["wall_height"], meta.get("source", "procedural"))
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise RimbenchError(f"{directory}: damaged house folder ({type(exc).__name__}: {exc})") from None
    if house.content_hash != meta.get("content_hash"):
        raise RimbenchError(f"{directory}: content hash mismatch (damaged or edited house)")
    return house


def load_house(seed: int, config: HouseConfig = HouseConfig()) -> House:
    """The house of a seed from the cache, building and caching it on a miss.

    Only houses of the default config are cached (their scene ids name just the seed)."""
    if config != HouseConfig():
        return generate_house(seed, config)
    directory = house_dir(scene_id_for_seed(int(seed)))
    if (directory / "house.json").is_file():
        try:
            return read_house(directory)
        except RimbenchError:
            pass  # rebuilt below
    house = generate_house(seed, config)
    save_house(house, directory)
    return house


def house_for_scene(scene_id: str) -> House:
    """The house an episode names: procedural houses by seed, imported ones from the cache."""
    prefix = f"rimbench-v{GENERATOR_VERSION}/house_"
    if scene_id.startswith(prefix):
        seed = int(scene_id[len(prefix):])
        if scene_id_for_seed(seed) == scene_id:
            return load_house(seed)
    directory = house_dir(scene_id)
    if (directory / "house.json").is_file():
        return read_house(directory)
    raise RimbenchError(f"unknown scene '{scene_id}' (not a procedural house of generator "
                        f"version {GENERATOR_VERSION}, and not imported into {cache_dir() / 'houses'})")
