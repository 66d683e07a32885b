"""ObjectNav episode sets in Habitat's layout, stored as gzipped JSON.

A file holds one benchmark split: the episodes (start pose, goal category, geodesic start
distance), the goal objects of each (scene, category) with their view points, the content
hash of every scene it uses, and a format version. As in Habitat, view points are navigable
positions within `view_radius` (1 m) of the object from which it can be seen; an episode
succeeds when `stop` is called within `success_distance` (0.1 m) of one of them.

Coordinates are rimbench's world frame (z up, metres): positions are [x, y, z] with z = 0
on the floor, rotations are quaternions [x, y, z, w] about z (Habitat stores y-up vectors;
the field names and meanings are the same).
"""

from __future__ import annotations

import gzip
import json
import math
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.house import House, generate_house, house_for_scene, load_house, view_region
from rimbench.scenes.navigability import GeodesicField, NavigationMesh
from rimbench.scenes.splits import split_seeds

FORMAT_VERSION = "1"
VIEW_POINT_SPACING = 0.1     # m between view points (every other 5 cm navigability cell)
MIN_GEODESIC, MAX_GEODESIC = 1.0, 30.0   # Habitat's episode generator bounds
MIN_GEO_EUCLID_RATIO = 1.1   # nearly straight episodes are kept only rarely, as in Habitat
STRAIGHT_KEEP_PROB = 0.02
VISIBILITY_SAMPLES = 24      # rays per view point, to points of the object's surface
GEODESIC_TOLERANCE = 0.003   # m: a recomputed start distance against the file's (check_episode_set)


def yaw_to_quat(yaw: float) -> list[float]:
    """[x, y, z, w] of a rotation by yaw about z."""
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def quat_to_yaw(q) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass(frozen=True)
class ViewPoint:
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float]   # facing the object
    iou: float                                     # fraction of sample rays that reach it


@dataclass(frozen=True)
class Goal:
    object_id: int
    object_category: str
    position: tuple[float, float, float]           # centre of its bounding box
    room_id: int | None
    room_name: str | None
    view_points: tuple[ViewPoint, ...]


@dataclass(frozen=True)
class Episode:
    episode_id: str
    scene_id: str
    start_position: tuple[float, float, float]
    start_rotation: tuple[float, float, float, float]
    object_category: str
    info: dict = field(default_factory=dict)   # geodesic_distance, euclidean_distance, closest_goal_object_id
    shortest_paths: list | None = None

    @property
    def start_yaw(self) -> float:
        return quat_to_yaw(self.start_rotation)


@dataclass
class EpisodeSet:
    benchmark: str
    split: str
    episodes: list[Episode]
    goals_by_category: dict[str, list[Goal]]        # key f"{scene_id}_{category}", as Habitat
    scene_hashes: dict[str, str]
    category_to_task_category_id: dict[str, int]
    version: str = FORMAT_VERSION

    def goals(self, episode: Episode) -> list[Goal]:
        return self.goals_by_category[f"{episode.scene_id}_{episode.object_category}"]

    def check_scene(self, house: House) -> None:
        expected = self.scene_hashes.get(house.scene_id)
        if expected is None:
            raise RimbenchError(f"episode set {self.benchmark}/{self.split} has no scene "
                                f"'{house.scene_id}'")
        if expected != house.content_hash:
            raise RimbenchError(f"scene {house.scene_id} does not match the episode set "
                                f"{self.benchmark}/{self.split} (content hash {house.content_hash[:12]}, "
                                f"episodes were made for {expected[:12]}): regenerate the episodes or "
                                f"use the rimbench version they were made with")

    # -- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        def goal(g: Goal) -> dict:
            d = asdict(g)
            d["view_points"] = [{"agent_state": {"position": _r(v.position), "rotation": _r(v.rotation)},
                                 "iou": round(v.iou, 3)} for v in g.view_points]
            d["position"] = _r(g.position)
            return d

        return {"version": self.version, "benchmark": self.benchmark, "split": self.split,
                "coordinates": "z-up", "scene_hashes": dict(sorted(self.scene_hashes.items())),
                "category_to_task_category_id": self.category_to_task_category_id,
                "goals_by_category": {k: [goal(g) for g in v]
                                      for k, v in sorted(self.goals_by_category.items())},
                "episodes": [{**asdict(e), "start_position": _r(e.start_position),
                              "start_rotation": _r(e.start_rotation)} for e in self.episodes]}

    def save(self, path: str | Path) -> Path:
        data = json.dumps(self.to_dict(), separators=(",", ":")).encode()
        # mtime=0 keeps the gzip bytes identical for identical content.
        return atomic_write_bytes(path, gzip.compress(data, mtime=0))

    @classmethod
    def load(cls, path: str | Path) -> "EpisodeSet":
        path = Path(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise RimbenchError(f"{path}: episode file not found") from None
        except OSError as exc:
            raise RimbenchError(f"{path}: cannot read the episode file ({exc.strerror or exc})") from None
        try:
            data = json.loads(gzip.decompress(raw))
        # zlib.error: a damaged deflate stream; RecursionError: absurdly deep JSON nesting
        except (OSError, EOFError, ValueError, zlib.error, RecursionError) as exc:
            raise RimbenchError(f"{path}: corrupt episode file ({type(exc).__name__}: {exc})") from None
        try:
            if data["version"] != FORMAT_VERSION:
                raise RimbenchError(f"{path}: episode format version {data['version']!r}, this "
                                    f"rimbench reads version {FORMAT_VERSION!r}")
            goals = {k: [_goal(g) for g in _typed(v, list, k)]
                     for k, v in _typed(data["goals_by_category"], dict, "goals_by_category").items()}
            episodes = [_episode(e) for e in _typed(data["episodes"], list, "episodes")]
            episode_set = cls(benchmark=data["benchmark"], split=data["split"], episodes=episodes,
                              goals_by_category=goals,
                              scene_hashes=_typed(data["scene_hashes"], dict, "scene_hashes"),
                              category_to_task_category_id=data["category_to_task_category_id"],
                              version=data["version"])
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            raise RimbenchError(f"{path}: corrupt episode file (missing or bad field {exc})") from None
        seen: set = set()
        for episode in episodes:
            if f"{episode.scene_id}_{episode.object_category}" not in goals:
                raise RimbenchError(f"{path}: episode {episode.episode_id} has no goals for "
                                    f"{episode.object_category} in {episode.scene_id}")
            if episode.scene_id not in episode_set.scene_hashes:
                raise RimbenchError(f"{path}: episode {episode.episode_id} names scene "
                                    f"{episode.scene_id}, which has no content hash in the file")
            # results are keyed by episode id: a repeated one would be run once, counted twice
            if episode.episode_id in seen:
                raise RimbenchError(f"{path}: episode id {episode.episode_id!r} appears twice")
            seen.add(episode.episode_id)
        return episode_set


def _r(values) -> list[float]:
    return [round(float(v), 4) for v in values]


# -- reading: a field of the wrong type or length is a ValueError naming it (EpisodeSet.load
# turns it into one error naming the file), not an object that fails somewhere later
def _typed(value, kind: type, name: str):
    if not isinstance(value, kind):
        raise ValueError(f"{name}: {value!r:.60} is not a {kind.__name__}")
    return value


def _vector(value, n: int, name: str) -> tuple:
    """A position (n = 3) or quaternion (n = 4) as a tuple."""
    if not (isinstance(value, list) and len(value) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
        raise ValueError(f"{name}: {value!r:.60} is not {n} numbers")
    return tuple(value)


def _goal(g: dict) -> Goal:
    return Goal(object_id=g["object_id"], object_category=g["object_category"],
                position=_vector(g["position"], 3, "goal position"), room_id=g["room_id"],
                room_name=g["room_name"],
                view_points=tuple(ViewPoint(_vector(v["agent_state"]["position"], 3, "view point position"),
                                            _vector(v["agent_state"]["rotation"], 4, "view point rotation"),
                                            v["iou"]) for v in g["view_points"]))


def _episode(e: dict) -> Episode:
    return Episode(episode_id=_typed(e["episode_id"], str, "episode_id"),
                   scene_id=_typed(e["scene_id"], str, "scene_id"),
                   start_position=_vector(e["start_position"], 3, "start_position"),
                   start_rotation=_vector(e["start_rotation"], 4, "start_rotation"),
                   object_category=_typed(e["object_category"], str, "object_category"),
                   info=_typed(e["info"], dict, "info"), shortest_paths=e.get("shortest_paths"))


# -- view points ------------------------------------------------------------------------------
class Visibility:
    """Ray-cast visibility of house objects from a camera height (visual geometry only)."""

    def __init__(self, house: House):
        self.house = house
        self.model = house.model
        self.data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, self.data)
        self.geom_object = house.object_of_geom(self.model)
        self.groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)   # visual group 0 only

    def surface_points(self, instance_id: int, rng: np.random.Generator) -> np.ndarray:
        """Points on the object's visual meshes (world), pulled 1 cm towards its centre."""
        model, data = self.model, self.data
        points = []
        for g in np.nonzero(self.geom_object == instance_id)[0]:
            mesh = model.geom_dataid[g]
            if mesh < 0:
                continue
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            local = model.mesh_vert[start:start + count]
            points.append(local @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        points = np.concatenate(points)
        choice = rng.choice(len(points), size=min(VISIBILITY_SAMPLES, len(points)), replace=False)
        points = points[choice]
        centre = points.mean(axis=0)
        direction = centre - points
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        return points + 0.01 * direction / np.maximum(norm, 1e-9)

    def fraction_visible(self, eye: np.ndarray, targets: np.ndarray, instance_id: int) -> float:
        vectors = targets - eye
        distances = np.linalg.norm(vectors, axis=1)
        unit = (vectors / distances[:, None]).ravel()
        geom_ids = np.zeros(len(targets), dtype=np.int32)
        hit = np.zeros(len(targets), dtype=np.float64)
        mujoco.mj_multiRay(self.model, self.data, eye.astype(np.float64), unit, self.groups, 1, -1,
                           geom_ids, hit, None, len(targets), float(distances.max() + 1.0))
        seen = (geom_ids >= 0) & (self.geom_object[np.maximum(geom_ids, 0)] == instance_id)
        return float(seen.mean())


def view_points(house: House, nav: NavigationMesh, instance_id: int, camera_height: float,
                visibility: Visibility, rng: np.random.Generator,
                radius: float = 1.0) -> tuple[ViewPoint, ...]:
    """Navigable points on a 0.1 m lattice within `radius` of the object that see it."""
    obj = next(o for o in house.objects if o.instance_id == instance_id)
    mask = view_region(nav, obj.footprint, radius)
    step = max(1, round(VIEW_POINT_SPACING / nav.grid.resolution))
    lattice = np.zeros_like(mask)
    lattice[::step, ::step] = True
    cells = np.argwhere(mask & lattice)
    if not len(cells):
        return ()
    targets = visibility.surface_points(instance_id, rng)
    centre = (np.asarray(obj.bbox_min) + np.asarray(obj.bbox_max)) / 2
    result = []
    for xy in nav.grid.cell_to_world((cells[:, 0], cells[:, 1])):
        eye = np.array([xy[0], xy[1], camera_height])
        iou = visibility.fraction_visible(eye, targets, instance_id)
        if iou > 0:
            yaw = math.atan2(centre[1] - xy[1], centre[0] - xy[0])
            result.append(ViewPoint((float(xy[0]), float(xy[1]), 0.0), tuple(yaw_to_quat(yaw)), iou))
    return tuple(result)


def goals_for_house(house: House, nav: NavigationMesh, camera_height: float, categories,
                    radius: float, seed: int) -> dict[str, list[Goal]]:
    """Goals (objects with at least one view point) per category present in the house."""
    rng = np.random.default_rng(seed)
    visibility = Visibility(house)
    rooms = {r.room_id: r.room_type for r in house.rooms}
    goals: dict[str, list[Goal]] = {}
    for obj in house.objects:
        if obj.category not in categories:
            continue
        points = view_points(house, nav, obj.instance_id, camera_height, visibility, rng, radius)
        if not points:
            continue
        centre = tuple(float(v) for v in (np.asarray(obj.bbox_min) + np.asarray(obj.bbox_max)) / 2)
        goals.setdefault(obj.category, []).append(
            Goal(object_id=obj.instance_id, object_category=obj.category, position=centre,
                 room_id=obj.room_id, room_name=rooms.get(obj.room_id), view_points=points))
    return goals


def goal_targets(goals: list[Goal]) -> np.ndarray:
    return np.array([vp.position[:2] for g in goals for vp in g.view_points])


def sample_episodes(house: House, nav: NavigationMesh, goals: dict[str, list[Goal]], count: int,
                    rng: np.random.Generator, first_id: int = 0) -> list[Episode]:
    """Episodes with start-to-goal geodesic distances in [1, 30] m, categories balanced."""
    fields = {c: GeodesicField(nav, goal_targets(g)) for c, g in goals.items()}
    per_goal: dict[int, GeodesicField] = {}

    def _goal_field(goal: Goal) -> GeodesicField:
        if goal.object_id not in per_goal:
            per_goal[goal.object_id] = GeodesicField(nav, goal_targets([goal]))
        return per_goal[goal.object_id]

    categories = sorted(goals)
    episodes: list[Episode] = []
    order: list[str] = []
    tries = 0
    while len(episodes) < count and categories and tries < 50 * count:
        tries += 1
        if not order:   # cycle through the categories in a fresh random order
            order = [categories[i] for i in rng.permutation(len(categories))]
        category = order[-1]
        start = nav.sample(rng, 1)[0]
        field_ = fields[category]
        geodesic = float(field_.distance_at(start))
        if not MIN_GEODESIC <= geodesic <= MAX_GEODESIC:
            continue
        targets = goal_targets(goals[category])
        euclid = float(np.linalg.norm(targets - start, axis=1).min())
        if geodesic / max(euclid, 1e-6) < MIN_GEO_EUCLID_RATIO and rng.random() > STRAIGHT_KEEP_PROB:
            continue
        order.pop()
        closest = min(goals[category], key=lambda g: float(_goal_field(g).distance_at(start)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        episodes.append(Episode(
            episode_id=str(first_id + len(episodes)), scene_id=house.scene_id,
            start_position=(float(start[0]), float(start[1]), 0.0),
            start_rotation=tuple(yaw_to_quat(yaw)), object_category=category,
            info={"geodesic_distance": round(geodesic, 4), "euclidean_distance": round(euclid, 4),
                  "closest_goal_object_id": closest.object_id}))
    return episodes


def generate_episode_set(benchmark, split: str, seeds=None, per_house: int | None = None,
                         progress: bool = True) -> EpisodeSet:
    """Sample a benchmark split's episodes over its houses (deterministic per house seed).

    `seeds` may also name scenes by id (an imported scan, `import/NAME-HASH`): its sampling
    seed is then a stable hash of the id, so an imported scene becomes an episode set too.
    """

    embodiment = get_embodiment(benchmark.robot)
    camera = benchmark.camera()
    seeds = list(split_seeds(split) if seeds is None else seeds)
    per_house = benchmark.episodes_per_house(split) if per_house is None else per_house
    episodes, goals_by_category, hashes = [], {}, {}
    for seed in tqdm(seeds, desc=f"episodes {benchmark.name}/{split}", unit="house",
                     disable=not progress):
        if isinstance(seed, str):
            house, seed = house_for_scene(seed), zlib.crc32(seed.encode())
        else:
            house = load_house(seed)
        nav = house.navmesh(embodiment.radius, embodiment.height)
        rng = np.random.default_rng([seed, 7919])
        goals = goals_for_house(house, nav, camera.height_m, benchmark.categories,
                                benchmark.view_radius, seed)
        new = sample_episodes(house, nav, goals, per_house, rng, first_id=len(episodes))
        used = {e.object_category for e in new}
        for category in used:
            goals_by_category[f"{house.scene_id}_{category}"] = goals[category]
        episodes.extend(new)
        hashes[house.scene_id] = house.content_hash
    ids = {c: i for i, c in enumerate(benchmark.categories)}
    return EpisodeSet(benchmark=benchmark.name, split=split, episodes=episodes,
                      goals_by_category=goals_by_category, scene_hashes=hashes,
                      category_to_task_category_id=ids)


def check_episode_set(benchmark, split: str, scenes=None, full: bool = False,
                      progress: bool = False) -> list[str]:
    """What differs when a split's houses are built on this machine: one line per problem.

    Each house is built from its seed (no house cache) and must give the content hash the
    episode set records, and each of its episodes the recorded geodesic start distance. With
    `full`, the whole split is sampled again (goals, view points, starts) and must equal the
    file. `scenes` limits the check to some scene ids (a CI sample). Use a fresh RIMBENCH_CACHE:
    only the convex decompositions are read from it, but a stale one could hide a change.
    """
    path = benchmark.episode_file(split)
    episode_set = EpisodeSet.load(path)
    embodiment = get_embodiment(benchmark.robot)
    problems = []
    chosen = sorted(episode_set.scene_hashes if scenes is None else scenes)
    for scene_id in tqdm(chosen, desc=f"check {benchmark.name}/{split}", unit="house",
                         disable=not progress):
        if scene_id not in episode_set.scene_hashes:
            problems.append(f"{path.name}: no scene {scene_id}")
            continue
        house = generate_house(int(scene_id.rsplit("_", 1)[1]))
        expected = episode_set.scene_hashes[scene_id]
        if house.content_hash != expected:
            problems.append(f"{scene_id}: content hash {house.content_hash[:12]}, "
                            f"{path.name} records {expected[:12]}")
            continue
        nav = house.navmesh(embodiment.radius, embodiment.height)
        for episode in (e for e in episode_set.episodes if e.scene_id == scene_id):
            field_ = GeodesicField(nav, goal_targets(episode_set.goals(episode)))
            geodesic = round(float(field_.distance_at(np.asarray(episode.start_position[:2]))), 4)
            recorded = episode.info["geodesic_distance"]
            # The file's view points are rounded to 0.1 mm, so fast marching starts from
            # slightly moved targets (measured: up to 1 mm); a changed navmesh moves a
            # geodesic by centimetres, and `full` compares the unrounded sampling exactly.
            if abs(geodesic - recorded) > GEODESIC_TOLERANCE:
                problems.append(f"{scene_id} episode {episode.episode_id}: geodesic distance "
                                f"{geodesic} m, {path.name} records {recorded} m")
    if full and not problems:
        seeds = [int(s.rsplit("_", 1)[1]) for s in sorted(episode_set.scene_hashes)]
        again = generate_episode_set(benchmark, split, seeds=seeds, progress=progress).to_dict()
        again = json.loads(json.dumps(again))   # tuples -> lists, as read from the file
        stored = json.loads(gzip.decompress(path.read_bytes()))
        for key in stored:
            if again.get(key) != stored[key]:
                problems.append(f"{path.name}: '{key}' differs when the split is sampled again")
    return problems
