"""Import a user's static indoor mesh with per-object labels as a rimbench House.

    rimbench scenes import scene.glb --labels labels.json

``import_scene`` turns a .glb, .obj or .ply mesh plus a labels file into the same `House`
type the procedural generator returns (source="import", seed=None), so the scene can be
navigated and used for ObjectNav episodes.

Labels file (JSON)
------------------
::

    {"up": "y",             # optional: the file's up axis, "z" or "y". Default "y" for .glb
                            #   (glTF convention), "z" for .obj and .ply. "y" rotates +90 deg
                            #   about x: (x, y, z) -> (x, -z, y).
     "scale": 1.0,          # optional: metres per file unit (applied after the rotation)
     "instances": [         # required (may be empty): the labelled objects
        {"id": "chair_1", "category": "chair", "node": "chair_1"},
        {"id": "sofa_0", "category": "sofa", "faces": [0, 1, 2]}
     ],
     "rooms": [             # optional: default one room ("room") over the building's xy box
        {"room_id": 0, "room_type": "living_room", "polygon": [[0, 0], [4, 0], [4, 3], [0, 3]]}
     ]}

- ``id``: a unique non-empty string; ``category``: an MP3D category (categories.py).
- ``node``: a scene-graph node name or a geometry name of the file (GLB nodes, OBJ ``o``/``g``
  groups); the instance gets every triangle of that node and of the nodes below it.
- ``faces``: triangle indices of the concatenated mesh: for a single mesh (PLY) the file's
  face order; for a scene, its geometry nodes concatenated in sorted node-name order.
- Exactly one of ``node`` / ``faces`` per instance; no triangle may belong to two instances.
- ``room_id``: a unique non-negative integer; ``room_type``: any non-empty string (the
  procedural types are living_room, kitchen, dining_room, bedroom, bathroom, office, gym,
  corridor).
- ``polygon``: the room outline in the imported frame (z-up, metres, after "up" and
  "scale"; the floor shift moves z only). `House.navmesh` keeps only cells inside some room
  polygon, so the rooms together must cover the walkable floor *including doorways* (draw
  them to the wall centre lines, as the procedural plans do). Objects get the room whose
  polygon contains their footprint centre (else the nearest room within 1 m, else None).
- Unknown keys are errors (they are usually typos).

Conversion
----------
Node transforms are applied, then the up-axis rotation and the scale. The floor is the
lowest large up-facing horizontal surface of the building (the lowest 2 cm height bin of
up-facing triangles holding at least 10% of the area of the largest such bin; min z when
there is none) and is moved to z = 0; x and y are kept.

Everything not labelled is the building (floor, walls, ceiling, fixed furniture). Convex
hulls are a poor fit for a whole building, so its collision geometry is its *surface*
voxelised at ``BUILDING_PITCH`` (5 cm, on a grid aligned with the navigation grid, z = 0 on
a voxel boundary) and merged into axis-aligned box geoms (runs along x, merged along y,
then z). Sample points (a barycentric lattice of at most pitch / 2 per triangle) are nudged
0.1 mm behind their triangle, so a surface on a voxel boundary fills the voxel behind it:

- the floor becomes a 5 cm slab just below z = 0: collision for the wheels, invisible to
  navigability (which rasterises collision between 0.05 m and the robot's height);
- a wall becomes the voxels of its two faces, and then solid: horizontal runs (along x or
  y) of at most ``MAX_FILLED_GAP`` (0.30 m) of empty voxels between occupied ones are
  filled. No robot (the smallest is 0.36 m wide) passes a gap that narrow, so walls up to
  0.40 m thick are solid and no passage closes. A wall is never merged with the floor into
  one convex piece, so it stays as thin as it is (plus at most one voxel per side when its
  faces are off the grid; a doorway narrows by as much);
- walls off the x / y axes become staircases of boxes (more geoms, same 5 cm accuracy).

Memory: the voxels are kept sparse and gap-filled in xy tiles, so an import's peak memory
grows with the building's surface, not with its bounding box x height. Before the voxel work
the peak is estimated from the building's surface area and the face count, and a scan over
``max_memory_gb`` (default 4) fails with the estimate and the option to raise it.

Ceiling triangles (facing down, above half the building's height) are drawn in the ceiling
group (hidden from top-down views). One light hangs 0.1 m under the top of the building
over the centre of each room.

Each labelled instance: one visual mesh geom per source node and colour group (contype 0),
and convex collision pieces from `rimbench.scenes.convex.convex_parts` (CoACD, cached) of
each connected component (of the whole instance when it has more than 24 components); flat
components get a 1 cm thick box. Its ObjectInstance has kind = the label's id, variant 0,
position = footprint centre at the object's lowest point, yaw = footprint orientation (the
geometry itself stays in world orientation), the world bounding box of its triangles and a
minimum-area oriented footprint rectangle (4 corners, counter-clockwise).

Colours: MuJoCo geoms take one rgba, so triangles are grouped by colour (face colours,
vertex colours, or texture colours sampled at the vertices' UVs, quantised to 6 levels per
channel, at most 32 groups per node: smaller groups join the nearest colour) and each group
is drawn in its mean colour; a mesh without colours uses its material's base colour.
Textures themselves are dropped.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from dm_control import mjcf
from scipy.spatial import ConvexHull, QhullError

import rimbench  # noqa: F401  (GL backend before mujoco users)
from rimbench.errors import RimbenchError
from rimbench.scenes.categories import category_id
from rimbench.scenes.convex import DecompositionParams, convex_parts
from rimbench.scenes.house import (CEILING_GROUP, SCENE_NAME, House, ObjectInstance, RoomInfo,
                                   plain_xml)
from rimbench.sim.contact import (COLLISION_GROUP, WORLD_CONAFFINITY, WORLD_CONTYPE,
                                  WORLD_VISUAL_GROUP)

__all__ = ["import_scene", "SUPPORTED_EXTENSIONS", "BUILDING_PITCH", "IMPORTER_VERSION"]

IMPORTER_VERSION = "1"
SUPPORTED_EXTENSIONS = (".glb", ".obj", ".ply")
DEFAULT_UP = {".glb": "y", ".obj": "z", ".ply": "z"}
BUILDING_PITCH = 0.05        # m: voxel size of the building's collision boxes
MAX_FILLED_GAP = 0.30        # m: horizontal gaps this narrow inside the building are filled
FLOOR_BIN = 0.02             # m: height bins of the floor estimate
MAX_COMPONENTS = 24          # more connected components: decompose the instance as a whole
DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)
COLLISION_RGBA = (0.3, 0.8, 0.3, 0.3)
_COLOUR_LEVELS = 6
MAX_COLOUR_GROUPS = 32       # visual geoms per source node (and ceiling / not ceiling)
_NUDGE = 1e-4                # m behind the surface
_TOP_KEYS = {"up", "scale", "instances", "rooms"}
_INSTANCE_KEYS = {"id", "category", "node", "faces"}
_ROOM_KEYS = {"room_id", "room_type", "polygon"}
_SCENE_ID = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*")


# ======================================================================================
# Labels
# ======================================================================================


@dataclass(frozen=True)
class _Label:
    id: str
    category: str
    node: str | None
    faces: np.ndarray | None


@dataclass(frozen=True)
class _Labels:
    up: str
    scale: float
    instances: tuple[_Label, ...]
    rooms: tuple[RoomInfo, ...] | None


def _r(values) -> tuple[float, ...]:
    """Floats rounded as house.json stores them, so a saved house reads back equal."""
    return tuple(round(float(v), 6) + 0.0 for v in values)   # + 0.0: no -0.0


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _parse_labels(raw: bytes, where: str, ext: str) -> _Labels:
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise RimbenchError(f"{where}: not a JSON file ({_one_line(exc)})") from None
    if not isinstance(doc, dict):
        raise RimbenchError(f"{where}: expected a JSON object with an 'instances' list")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise RimbenchError(f"{where}: unknown key {unknown[0]!r}; expected {', '.join(sorted(_TOP_KEYS))}")
    if "instances" not in doc:
        raise RimbenchError(f"{where}: missing key 'instances'")
    up = doc.get("up", DEFAULT_UP[ext])
    if up not in ("y", "z"):
        raise RimbenchError(f"{where}: 'up' must be \"y\" or \"z\", got {up!r}")
    scale = doc.get("scale", 1.0)
    if not _is_number(scale) or scale <= 0:
        raise RimbenchError(f"{where}: 'scale' must be a positive number (metres per unit), got {scale!r}")
    if not isinstance(doc["instances"], list):
        raise RimbenchError(f"{where}: 'instances' must be a list")
    labels, seen = [], set()
    for i, item in enumerate(doc["instances"]):
        if not isinstance(item, dict):
            raise RimbenchError(f"{where}: instances[{i}] must be an object")
        name = item.get("id")
        if not isinstance(name, str) or not name:
            raise RimbenchError(f"{where}: instances[{i}] needs a non-empty string 'id'")
        what = f"{where}: instance {name!r}"
        unknown = sorted(set(item) - _INSTANCE_KEYS)
        if unknown:
            raise RimbenchError(f"{what}: unknown key {unknown[0]!r}; expected {', '.join(sorted(_INSTANCE_KEYS))}")
        if name in seen:
            raise RimbenchError(f"{what}: duplicate instance id")
        seen.add(name)
        if "category" not in item:
            raise RimbenchError(f"{what}: missing key 'category'")
        try:
            category_id(item["category"])
        except RimbenchError as exc:
            raise RimbenchError(f"{what}: {exc}") from None
        has_node, has_faces = "node" in item, "faces" in item
        if has_node == has_faces:
            raise RimbenchError(f"{what}: needs exactly one of 'node' or 'faces'")
        node, faces = None, None
        if has_node:
            node = item["node"]
            if not isinstance(node, str) or not node:
                raise RimbenchError(f"{what}: 'node' must be a non-empty string")
        else:
            f = item["faces"]
            if (not isinstance(f, list) or not f
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in f)):
                raise RimbenchError(f"{what}: 'faces' must be a non-empty list of integer face indices")
            faces = np.unique(np.asarray(f, dtype=np.int64))
        labels.append(_Label(name, item["category"], node, faces))
    rooms = None
    if "rooms" in doc:
        rooms = _parse_rooms(doc["rooms"], where)
    return _Labels(up, float(scale), tuple(labels), rooms)


def _parse_rooms(items, where: str) -> tuple[RoomInfo, ...]:
    if not isinstance(items, list) or not items:
        raise RimbenchError(f"{where}: 'rooms' must be a non-empty list (leave it out for one room)")
    rooms, ids = [], set()
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise RimbenchError(f"{where}: rooms[{i}] must be an object")
        unknown = sorted(set(item) - _ROOM_KEYS)
        if unknown:
            raise RimbenchError(f"{where}: rooms[{i}]: unknown key {unknown[0]!r}; expected {', '.join(sorted(_ROOM_KEYS))}")
        missing = sorted(_ROOM_KEYS - set(item))
        if missing:
            raise RimbenchError(f"{where}: rooms[{i}]: missing key {missing[0]!r}")
        rid, rtype, poly = item["room_id"], item["room_type"], item["polygon"]
        if not isinstance(rid, int) or isinstance(rid, bool) or rid < 0:
            raise RimbenchError(f"{where}: rooms[{i}]: 'room_id' must be a non-negative integer, got {rid!r}")
        if rid in ids:
            raise RimbenchError(f"{where}: rooms[{i}]: duplicate room_id {rid}")
        ids.add(rid)
        if not isinstance(rtype, str) or not rtype:
            raise RimbenchError(f"{where}: rooms[{i}]: 'room_type' must be a non-empty string")
        if (not isinstance(poly, list) or len(poly) < 3
                or not all(isinstance(p, list) and len(p) == 2 and all(_is_number(v) for v in p) for p in poly)):
            raise RimbenchError(f"{where}: rooms[{i}]: 'polygon' must be a list of at least 3 [x, y] points")
        rooms.append(RoomInfo(rid, rtype, tuple(_r(p) for p in poly)))
    return tuple(rooms)


# ======================================================================================
# Mesh loading
# ======================================================================================


@dataclass
class _Part:
    """One geometry node of the file, in the imported frame."""
    node: str
    names: frozenset[str]     # node name, geometry name and ancestor node names
    vertices: np.ndarray      # (n, 3) float64
    faces: np.ndarray         # (m, 3) int64
    face_rgba: np.ndarray     # (m, 4) float in [0, 1]


def _face_colours(mesh: trimesh.Trimesh) -> np.ndarray:
    """(faces, 4) rgba in [0, 1] of a mesh's triangles (textures sampled at vertex UVs)."""
    n = len(mesh.faces)
    visual = mesh.visual
    try:
        kind = visual.kind
        if kind == "texture":
            base = None
            material = getattr(visual, "material", None)
            try:
                colours = visual.to_color().vertex_colors
                if colours is not None and len(colours) == len(mesh.vertices):
                    return np.asarray(colours, float)[mesh.faces].mean(axis=1) / 255.0
            except Exception:
                pass
            if material is not None:
                base = np.asarray(material.main_color, float) / 255.0
            return np.tile(base if base is not None else DEFAULT_RGBA, (n, 1))
        if kind == "face":
            return np.asarray(visual.face_colors, float)[:, :4] / 255.0
        if kind == "vertex":
            return np.asarray(visual.vertex_colors, float)[mesh.faces, :4].mean(axis=1) / 255.0
        material = getattr(visual, "material", None)
        if material is not None:
            return np.tile(np.asarray(material.main_color, float) / 255.0, (n, 1))
    except Exception:
        pass
    return np.tile(DEFAULT_RGBA, (n, 1))


def _load_parts(path: Path, ext: str) -> list[_Part]:
    where = str(path)
    kwargs = {"process": False}
    if ext == ".obj":
        kwargs.update(split_objects=True, split_groups=True, group_material=False)
    try:
        loaded = trimesh.load(str(path), file_type=ext[1:], **kwargs)
    except Exception as exc:
        raise RimbenchError(f"{where}: cannot read as a {ext[1:].upper()} mesh "
                            f"({type(exc).__name__}: {_one_line(exc)[:200]})") from None
    parts: list[_Part] = []
    if isinstance(loaded, trimesh.Scene):
        graph = loaded.graph
        parents, base = graph.transforms.parents, graph.base_frame
        for node in sorted(graph.nodes_geometry):
            transform, geometry_name = graph[node]
            mesh = loaded.geometry.get(geometry_name)
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                continue
            names, up = {node, geometry_name}, parents.get(node)
            while up is not None and up != base and up not in names:
                names.add(up)
                up = parents.get(up)
            vertices = trimesh.transform_points(np.asarray(mesh.vertices, float), transform)
            parts.append(_Part(node, frozenset(names), vertices,
                               np.asarray(mesh.faces, np.int64), _face_colours(mesh)))
    elif isinstance(loaded, trimesh.Trimesh):
        if len(loaded.faces):
            parts.append(_Part(path.stem, frozenset(), np.asarray(loaded.vertices, float),
                               np.asarray(loaded.faces, np.int64), _face_colours(loaded)))
    else:
        raise RimbenchError(f"{where}: not a triangle mesh (trimesh read a {type(loaded).__name__})")
    if not parts:
        raise RimbenchError(f"{where}: contains no triangles")
    for part in parts:
        if not np.isfinite(part.vertices).all():
            raise RimbenchError(f"{where}: node {part.node!r} has non-finite vertices")
    return parts


# ======================================================================================
# Geometry helpers
# ======================================================================================


def _estimate_floor(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Height of the lowest large up-facing horizontal surface (min z when there is none)."""
    if len(faces) == 0:
        return float(vertices[:, 2].min())
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        nz = cross[:, 2] / (2 * area)
    up = (area > 1e-12) & (nz > 0.95)
    if not up.any():
        return float(vertices[faces].reshape(-1, 3)[:, 2].min())
    z = tri[up, :, 2].mean(axis=1)
    a = area[up]
    bins = np.floor(z / FLOOR_BIN).astype(np.int64)
    uniq, inverse = np.unique(bins, return_inverse=True)
    totals = np.bincount(inverse, weights=a)
    first = int(np.flatnonzero(totals >= 0.1 * totals.max())[0])
    near = np.abs(bins - uniq[first]) <= 1
    return float(np.average(z[near], weights=a[near]))


def _clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh | None:
    """A merged, non-degenerate mesh of these faces (None when too small for MuJoCo)."""
    if len(faces) == 0:
        return None
    used, compact = np.unique(faces, return_inverse=True)
    mesh = trimesh.Trimesh(vertices[used], compact.reshape(-1, 3), process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-9))
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        return None
    return mesh


def _colour_groups(face_rgba: np.ndarray) -> list[tuple[np.ndarray, tuple[float, ...]]]:
    """(face indices, mean rgba) per quantised colour, largest group first.

    At most MAX_COLOUR_GROUPS groups: the faces of smaller groups join the group of the
    nearest mean colour among the largest ones.
    """
    q = np.clip(np.round(face_rgba * (_COLOUR_LEVELS - 1)), 0, _COLOUR_LEVELS - 1).astype(np.int64)
    key = ((q[:, 0] * _COLOUR_LEVELS + q[:, 1]) * _COLOUR_LEVELS + q[:, 2]) * _COLOUR_LEVELS + q[:, 3]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 4))
    np.add.at(sums, inverse, face_rgba)
    means = sums / counts[:, None]
    order = np.argsort(-counts, kind="stable")
    if len(order) > MAX_COLOUR_GROUPS:
        keep = order[:MAX_COLOUR_GROUPS]
        nearest = keep[np.argmin(((means[:, None, :] - means[keep][None]) ** 2).sum(axis=2), axis=1)]
        inverse = nearest[inverse]
        counts = np.bincount(inverse, minlength=len(counts))
        sums = np.zeros((len(counts), 4))
        np.add.at(sums, inverse, face_rgba)
        means = sums / np.maximum(counts, 1)[:, None]
        order = [g for g in np.argsort(-counts, kind="stable") if counts[g] > 0]
    faces_by_group = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[faces_by_group], np.arange(len(counts) + 1))
    return [(faces_by_group[bounds[g]:bounds[g + 1]], tuple(round(float(v), 4) for v in means[g]))
            for g in order]


def _point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    x, y = float(p[0]), float(p[1])
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y):
            if x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
    return inside


def _polygon_distance(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("kd,kd->k", p - a, ab) / np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-12), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())


def _room_of(point: np.ndarray, rooms: tuple[RoomInfo, ...]) -> int | None:
    polys = [np.asarray(r.polygon, float) for r in rooms]
    for room, poly in zip(rooms, polys):
        if _point_in_polygon(point, poly):
            return room.room_id
    distances = [_polygon_distance(point, poly) for poly in polys]
    best = int(np.argmin(distances))
    return rooms[best].room_id if distances[best] <= 1.0 else None


def _footprint(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Minimum-area rectangle (4 CCW corners) around points and its orientation (rad)."""
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        hull = xy
    angles = [0.0]
    edges = np.roll(hull, -1, axis=0) - hull
    for e in edges:
        if np.hypot(*e) > 1e-9:
            angles.append(math.atan2(e[1], e[0]) % (math.pi / 2))
    best = None
    for angle in angles:
        c, s = math.cos(angle), math.sin(angle)
        local = hull @ np.array([[c, -s], [s, c]])       # rotate by -angle
        lo, hi = local.min(axis=0), local.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0] - 1e-9:
            best = (area, angle, lo, hi)
    _, angle, lo, hi = best
    pad = np.maximum(0.01 - (hi - lo), 0) / 2             # flat objects get 1 cm
    lo, hi = lo - pad, hi + pad
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    c, s = math.cos(angle), math.sin(angle)
    return corners @ np.array([[c, s], [-s, c]]), angle


# -- building collision: surface voxels merged into boxes --------------------------------
# Sparse voxels and xy tiles: memory grows with the building's surface, not with its
# bounding box x height (a dense grid of a 124 x 120 x 30 m scan is 3.7e9 voxels).
_SAMPLE_CHUNK = 2_000_000    # sample points per batch
_TILE_VOXELS = 1 << 24       # dense voxels per gap-filling tile, halo included
# peak memory of an import, fitted with benchmarks/importer_memory.py
_BASE_BYTES = 0.45e9         # libraries, one batch of samples, one tile
_BYTES_PER_FACE = 1e3        # the mesh, its colours and visual geoms
_BYTES_PER_VOXEL = 30        # per surface voxel (area / pitch^2): indices, runs
_BYTES_PER_SLANTED_VOXEL = 120   # more where the surface is off the axes: staircases of boxes


def _grid(points: np.ndarray, pitch: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """(origin, shape) of a voxel grid around the points with one empty voxel around them."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    origin = (np.floor(lo / pitch) - 1) * pitch          # z = 0 stays a voxel boundary
    return origin, tuple(int(v) for v in np.floor((hi - origin) / pitch) + 2)


def _lattice(n: int):
    """Barycentric weights (m, 3) of the lattice with n steps per edge, in batches of rows."""
    per_batch = max(1, _SAMPLE_CHUNK // (n + 1))
    for r0 in range(0, n + 1, per_batch):
        rows = np.arange(r0, min(r0 + per_batch, n + 1))
        counts = n + 1 - rows                          # row i holds j = i .. n
        i = np.repeat(rows, counts)
        j = i + np.arange(len(i)) - np.repeat(np.cumsum(counts) - counts, counts)
        a, b = (j - i) / n, i / n                      # all (a, b) with a + b <= 1
        yield np.stack([1 - a - b, a, b], axis=1)


def _surface_voxels(vertices: np.ndarray, faces: np.ndarray, pitch: float
                    ) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray] | None:
    """(origin (3,), grid shape, sorted flat indices (C order) of the voxels the surface
    passes through)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    keep = norm > 1e-12
    tri, normals = tri[keep], cross[keep] / norm[keep, None]
    if len(tri) == 0:
        return None
    origin, shape = _grid(tri.reshape(-1, 3), pitch)
    found, pending = np.zeros(0, np.int64), []
    # sample each triangle on a barycentric lattice with steps of at most pitch / 2
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    steps = np.maximum(np.ceil(longest / (pitch / 2)).astype(np.int64), 1)
    for n in np.unique(steps):
        members = np.flatnonzero(steps == n)
        for weights in _lattice(int(n)):
            per_chunk = max(1, _SAMPLE_CHUNK // len(weights))
            for start in range(0, len(members), per_chunk):
                sel = members[start:start + per_chunk]
                points = np.einsum("mk,tkd->tmd", weights, tri[sel])
                points -= _NUDGE * normals[sel][:, None, :]
                points = points.reshape(-1, 3)
                points -= origin
                points /= pitch
                cells = np.floor(points, out=points).astype(np.int64)
                pending.append(_sorted_unique(np.ravel_multi_index(cells.T, shape, mode="clip")))
                if sum(map(len, pending)) > max(len(found) // 4, _SAMPLE_CHUNK):
                    found, pending = _merge_sorted(found, pending), []
    return origin, shape, _merge_sorted(found, pending)


def _sorted_unique(values: np.ndarray) -> np.ndarray:
    """np.unique of an integer array by a sort (np.unique took 100x longer with numpy 2.4)."""
    values = np.sort(values)
    keep = np.ones(len(values), dtype=bool)
    np.not_equal(values[1:], values[:-1], out=keep[1:])
    return values[keep]


def _merge_sorted(found: np.ndarray, batches: list[np.ndarray]) -> np.ndarray:
    """The sorted union of sorted unique `found` and the batches.

    Inserting the new values copies `found` once; sorting everything again would take several.
    """
    if not batches:
        return found
    new = _sorted_unique(np.concatenate(batches))
    at = np.searchsorted(found, new)
    seen = found[np.minimum(at, len(found) - 1)] == new if len(found) else np.zeros(len(new), bool)
    return np.insert(found, at[~seen], new[~seen])


def _fill_thin_gaps(occupied: np.ndarray, max_gap: int) -> np.ndarray:
    """Fill horizontal runs (along x or y) of at most max_gap empty voxels between occupied ones.

    A surface voxelisation leaves the inside of a thick wall empty; no robot fits through a
    gap that narrow, so filling it makes the wall solid without closing any passage.
    """
    out = occupied.copy()
    for axis in (0, 1):
        n = occupied.shape[axis]
        shape = [1, 1, 1]
        shape[axis] = n
        index = np.arange(n, dtype=np.int16 if n < 2**15 else np.int32).reshape(shape)
        prev = np.maximum.accumulate(np.where(occupied, index, -1), axis=axis)
        nxt = np.flip(np.minimum.accumulate(np.flip(np.where(occupied, index, n), axis=axis),
                                            axis=axis), axis=axis)
        out |= (prev >= 0) & (nxt < n) & (nxt - prev - 1 <= max_gap)
    return out


def _x_runs(occupied: np.ndarray) -> np.ndarray:
    """Runs of occupied voxels along x (k, 4: y, z, x0, x1) of a dense grid."""
    a = np.pad(occupied.transpose(1, 2, 0), ((0, 0), (0, 0), (1, 1))).view(np.int8)
    d = np.diff(a, axis=2)
    starts, ends = np.argwhere(d == 1), np.argwhere(d == -1)   # (y, z, x), same order
    return np.column_stack([starts, ends[:, 2]]).astype(np.int32)


def _filled_runs(cells: np.ndarray, shape: tuple[int, int, int], max_gap: int) -> np.ndarray:
    """Runs along x (k, 4: y, z, x0, x1) of the voxels after _fill_thin_gaps.

    The grid is filled in dense xy tiles with a halo of max_gap voxels (the farthest a
    fill reaches), so every tile's core fills exactly as the whole grid would; runs cut at
    tile borders are joined afterwards.
    """
    nx, ny, nz = shape
    side = max(16, int(math.sqrt(_TILE_VOXELS / nz)) - 2 * max_gap)
    runs = [np.zeros((0, 4), np.int32)]
    for xa in range(0, nx, side):
        xb, xlo, xhi = min(xa + side, nx), max(xa - max_gap, 0), min(xa + side + max_gap, nx)
        slab = cells[np.searchsorted(cells, xlo * ny * nz):np.searchsorted(cells, xhi * ny * nz)]
        x, y, z = np.unravel_index(slab, shape)
        order = np.argsort(y, kind="stable")
        x, y, z = x[order], y[order], z[order]
        for ya in range(0, ny, side):
            yb, ylo, yhi = min(ya + side, ny), max(ya - max_gap, 0), min(ya + side + max_gap, ny)
            s = slice(*np.searchsorted(y, [ylo, yhi]))
            if s.start == s.stop:
                continue
            z0 = int(z[s].min())                # gaps are horizontal: crop the empty heights
            tile = np.zeros((xhi - xlo, yhi - ylo, int(z[s].max()) + 1 - z0), dtype=bool)
            tile[x[s] - xlo, y[s] - ylo, z[s] - z0] = True
            core = _fill_thin_gaps(tile, max_gap)[xa - xlo:xb - xlo, ya - ylo:yb - ylo]
            runs.append(_x_runs(core) + np.array([ya, z0, xa, xa], np.int32))
    r = np.concatenate(runs)
    r = r[np.lexsort((r[:, 2], r[:, 1], r[:, 0]))]
    new = np.ones(len(r), dtype=bool)
    new[1:] = (r[1:, 0] != r[:-1, 0]) | (r[1:, 1] != r[:-1, 1]) | (r[1:, 2] != r[:-1, 3])
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(r)) - 1
    return np.column_stack([r[first, :3], r[last, 3]])


def _merge_runs(keys: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group rows with equal keys and consecutive pos: (keys, first pos, last pos + 1)."""
    order = np.lexsort((pos,) + tuple(keys[:, i] for i in reversed(range(keys.shape[1]))))
    k, p = keys[order], pos[order]
    new = np.ones(len(p), dtype=bool)
    new[1:] = (k[1:] != k[:-1]).any(axis=1) | (p[1:] != p[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(p)) - 1
    return k[first], p[first], p[last] + 1


def _voxel_boxes(runs: np.ndarray) -> np.ndarray:
    """Axis-aligned boxes (k, 6: x0, y0, z0, x1, y1, z1 in voxels) covering runs along x."""
    if len(runs) == 0:
        return np.zeros((0, 6), dtype=np.int64)
    y, z, x0, x1 = runs.T
    # rows along x -> rectangles over y
    k, y0, y1 = _merge_runs(np.stack([z, x0, x1], 1), y)
    z, x0, x1 = k[:, 0], k[:, 1], k[:, 2]
    # rectangles -> boxes over z
    k, z0, z1 = _merge_runs(np.stack([x0, x1, y0, y1], 1), z)
    return np.stack([k[:, 0], k[:, 2], z0, k[:, 1], k[:, 3], z1], 1)


# ======================================================================================
# The import
# ======================================================================================


def _box_geoms_xml(origin: np.ndarray, boxes: np.ndarray, pitch: float) -> str:
    """The building's collision boxes as worldbody XML lines, written as dm_control would.

    A scan's building has 10^5 boxes or more; as mjcf elements they would cost about
    11 KB and 0.4 ms each.
    """
    lo = origin + boxes[:, :3] * pitch
    hi = origin + boxes[:, 3:] * pitch
    numbers = np.concatenate([(hi - lo) / 2, (lo + hi) / 2], axis=1).tolist()
    head = (f'type="box" contype="{WORLD_CONTYPE}" conaffinity="{WORLD_CONAFFINITY}" '
            f'group="{COLLISION_GROUP}"')
    rgba = " ".join("%.8g" % v for v in COLLISION_RGBA)
    lines = []
    for i, row in enumerate(numbers):
        size, pos = (" ".join("%.8g" % round(v, 6) for v in half) for half in (row[:3], row[3:]))
        lines.append(f'\n    <geom name="building_col{i}" {head} size="{size}" pos="{pos}" '
                     f'rgba="{rgba}"/>')
    return "".join(lines)


def _mesh_asset(root: mjcf.RootElement, name: str, mesh: trimesh.Trimesh) -> str:
    root.asset.add("mesh", name=name, inertia="shell",
                   file=mjcf.Asset(contents=mesh.export(file_type="stl"), extension=".stl"))
    return name


def _add_visuals(root, parent, prefix: str, pieces, offset: np.ndarray, ceiling_z: float | None
                 ) -> list[str]:
    """Visual mesh geoms of (vertices, faces, face_rgba) pieces; returns their names."""
    names = []
    for vertices, faces, face_rgba in pieces:
        groups = []
        if ceiling_z is not None:
            tri = vertices[faces]
            cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            norm = np.maximum(np.linalg.norm(cross, axis=1), 1e-300)
            ceiling = (cross[:, 2] / norm < -0.7) & (tri[:, :, 2].mean(axis=1) > ceiling_z)
            masks = [(~ceiling, WORLD_VISUAL_GROUP), (ceiling, CEILING_GROUP)]
        else:
            masks = [(np.ones(len(faces), bool), WORLD_VISUAL_GROUP)]
        for mask, group in masks:
            sel = np.flatnonzero(mask)
            if len(sel) == 0:
                continue
            for idx, rgba in _colour_groups(face_rgba[sel]):
                groups.append((faces[sel[idx]], rgba, group))
        for f, rgba, group in groups:
            mesh = _clean_mesh(vertices, f)
            if mesh is None:
                continue
            mesh.apply_translation(-offset)
            name = f"{prefix}_v{len(names)}"
            parent.add("geom", name=name, type="mesh", mesh=_mesh_asset(root, name, mesh),
                       rgba=list(rgba), group=group, contype=0, conaffinity=0)
            names.append(name)
    return names


def _instance_collision(mesh: trimesh.Trimesh, params: DecompositionParams) -> list:
    """Convex pieces (trimesh) and boxes ((centre, half size)) of an instance mesh."""
    components = mesh.split(only_watertight=False)
    if len(components) > MAX_COMPONENTS or len(components) == 0:
        components = [mesh]
    out = []
    for comp in components:
        pieces = convex_parts(comp, params) if len(comp.faces) >= 4 else []
        if pieces:
            out.extend(pieces)
        else:
            lo, hi = comp.bounds
            half = np.maximum((hi - lo) / 2, 0.005)
            out.append(((lo + hi) / 2, half))
    return out


def _default_scene_id(mesh_path: Path, mesh_bytes: bytes, label_bytes: bytes) -> str:
    h = hashlib.sha256()
    for chunk in (IMPORTER_VERSION.encode(), mesh_bytes, label_bytes):
        h.update(hashlib.sha256(chunk).digest())
    stem = re.sub(r"[^A-Za-z0-9_.\-]+", "_", mesh_path.stem) or "scene"
    return f"import/{stem}-{h.hexdigest()[:10]}"


def _estimated_gb(vertices: np.ndarray, faces: np.ndarray, total_faces: int
                  ) -> tuple[float, float]:
    """(estimated peak memory in GB of an import, area in m^2 of the building's faces)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    slanted = np.abs(cross).max(axis=1) < 0.9998 * double_area      # > 1 deg off every axis
    voxels, slanted_voxels = (0.5 * double_area[m].sum() / BUILDING_PITCH**2
                              for m in (slice(None), slanted))
    need = (_BASE_BYTES + total_faces * _BYTES_PER_FACE + voxels * _BYTES_PER_VOXEL
            + slanted_voxels * _BYTES_PER_SLANTED_VOXEL)
    return need / 1e9, voxels * BUILDING_PITCH**2


def _check_memory(mesh_path: Path, vertices: np.ndarray, faces: np.ndarray, total_faces: int,
                  max_memory_gb: float) -> None:
    """Refuse, before the voxel work, a scan whose estimated peak memory is over the budget."""
    need, area = _estimated_gb(vertices, faces, total_faces)
    if need <= max_memory_gb:
        return
    points = vertices[faces].reshape(-1, 3)
    size = points.max(axis=0) - points.min(axis=0)
    voxels = _grid(points, BUILDING_PITCH)[1]
    raise RimbenchError(
        f"{mesh_path}: a {size[0]:.0f} x {size[1]:.0f} x {size[2]:.0f} m scan "
        f"({voxels[0]} x {voxels[1]} x {voxels[2]} voxels of {BUILDING_PITCH:g} m, {total_faces} "
        f"faces, {area:.0f} m^2 of building surface) needs about {need:.1f} GB to import, over "
        f"the {max_memory_gb:g} GB budget; raise it with max_memory_gb "
        f"(rimbench scenes import --max-memory-gb {math.ceil(need)})")


def import_scene(mesh_path: str | Path, labels_path: str | Path, scene_id: str | None = None,
                 params: DecompositionParams | None = None, max_memory_gb: float = 4.0) -> House:
    """Import a static indoor mesh and its labels (see the module docstring) as a House.

    max_memory_gb: a scan whose estimated peak memory is larger fails up front.
    """
    mesh_path, labels_path = Path(mesh_path), Path(labels_path)
    params = params if params is not None else DecompositionParams()
    ext, mesh_bytes, label_bytes = _read_inputs(mesh_path, labels_path, scene_id)
    labels = _parse_labels(label_bytes, str(labels_path), ext)
    parts = _load_parts(mesh_path, ext)
    # frame: node transforms (done by the loader), up axis, scale
    rotate = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]) if labels.up == "y" else np.eye(3)
    for part in parts:
        part.vertices = (part.vertices @ rotate.T) * labels.scale
    owner = _triangle_owners(parts, labels, mesh_path, labels_path)
    total_faces = sum(len(p.faces) for p in parts)
    scene = _Scene(parts, owner)
    used = scene.building_vertices()
    if len(scene.building_faces):
        _check_memory(mesh_path, scene.vertices, scene.building_faces, total_faces, max_memory_gb)
    wall_height = round(float(max(used[:, 2].max(), 0.5)), 6)
    if labels.rooms is not None:
        rooms = labels.rooms
    else:
        (x0, y0), (x1, y1) = used[:, :2].min(axis=0), used[:, :2].max(axis=0)
        rooms = (RoomInfo(0, "room", (_r((x0, y0)), _r((x1, y0)), _r((x1, y1)), _r((x0, y1)))),)

    root = mjcf.RootElement(model=SCENE_NAME)
    building_boxes = _add_building(root, scene, rooms, wall_height)
    objects = tuple(_add_instance(root, scene, index, label, rooms, params, labels_path)
                    for index, label in enumerate(labels.instances))
    xml = plain_xml(root)
    # the building's boxes go where root.worldbody.add would have put them: before the lights
    at = xml.index('\n    <light name="light_0"')
    xml = xml[:at] + building_boxes + xml[at:]
    house = House(scene_id or _default_scene_id(mesh_path, mesh_bytes, label_bytes), None, rooms,
                  objects, xml, dict(root.get_assets()), wall_height, source="import")
    try:
        house.model
    except Exception as exc:  # pragma: no cover - a bug here, or a mesh MuJoCo rejects
        raise RimbenchError(f"{mesh_path}: the imported scene does not compile in MuJoCo "
                            f"({_one_line(exc)[:200]})") from None
    return house


def _read_inputs(mesh_path: Path, labels_path: Path, scene_id: str | None) -> tuple[str, bytes, bytes]:
    """(mesh extension, mesh bytes, labels bytes), with the inputs' errors as RimbenchErrors."""
    ext = mesh_path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise RimbenchError(f"{mesh_path}: unsupported mesh format {mesh_path.suffix or '(none)'!r}; "
                            f"expected one of {', '.join(SUPPORTED_EXTENSIONS)}")
    try:
        mesh_bytes = mesh_path.read_bytes()
    except OSError as exc:
        raise RimbenchError(f"{mesh_path}: cannot read ({exc.strerror or exc})") from None
    try:
        label_bytes = labels_path.read_bytes()
    except OSError as exc:
        raise RimbenchError(f"{labels_path}: cannot read ({exc.strerror or exc})") from None
    if scene_id is not None and (not isinstance(scene_id, str) or not _SCENE_ID.fullmatch(scene_id)
                                 or ".." in scene_id.split("/")):
        raise RimbenchError(f"scene id {scene_id!r}: use letters, digits, '_', '-', '.' and '/' "
                            f"separated names")
    if not mesh_bytes:
        raise RimbenchError(f"{mesh_path}: empty file")
    return ext, mesh_bytes, label_bytes


def _triangle_owners(parts: list[_Part], labels: _Labels, mesh_path: Path, labels_path: Path
                     ) -> list[np.ndarray]:
    """Per part, the index of the instance each triangle belongs to (-1: the building)."""
    offsets = np.cumsum([0] + [len(p.faces) for p in parts])
    total = int(offsets[-1])
    owner = [np.full(len(p.faces), -1, dtype=np.int64) for p in parts]
    node_names = set().union(*(p.names for p in parts))
    for index, label in enumerate(labels.instances):
        what = f"{labels_path}: instance {label.id!r}"
        claims = []
        if label.node is not None:
            if label.node not in node_names:
                raise RimbenchError(f"{what} names node {label.node!r} which is not in {mesh_path.name}")
            claims = [(k, np.arange(len(p.faces))) for k, p in enumerate(parts) if label.node in p.names]
        else:
            bad = label.faces[(label.faces < 0) | (label.faces >= total)]
            if len(bad):
                raise RimbenchError(f"{what} names face {int(bad[0])} which is not in {mesh_path.name} "
                                    f"({total} faces)")
            for k in range(len(parts)):
                sel = label.faces[(label.faces >= offsets[k]) & (label.faces < offsets[k + 1])]
                if len(sel):
                    claims.append((k, sel - offsets[k]))
        for k, faces in claims:
            taken = owner[k][faces]
            if (taken >= 0).any():
                other = labels.instances[int(taken[taken >= 0][0])].id
                raise RimbenchError(f"{what} shares triangles with instance {other!r}")
            owner[k][faces] = index
    return owner


class _Scene:
    """The parts moved so the floor is at z = 0, and their vertices and triangles concatenated."""

    def __init__(self, parts: list[_Part], owner: list[np.ndarray]):
        self.parts, self.owner = parts, owner
        vertices = np.concatenate([p.vertices for p in parts])
        self.vertex_offsets = np.cumsum([0] + [len(p.vertices) for p in parts])
        self.building_faces = np.concatenate([p.faces[owner[k] < 0] + self.vertex_offsets[k]
                                              for k, p in enumerate(parts)])
        if len(self.building_faces):
            floor = _estimate_floor(vertices, self.building_faces)
        else:
            floor = float(vertices[:, 2].min())
        for part in parts:
            part.vertices = part.vertices - np.array([0.0, 0.0, floor])
        self.vertices = vertices - np.array([0.0, 0.0, floor])

    def building_vertices(self) -> np.ndarray:
        """The building's vertices (all of them when everything is labelled)."""
        if len(self.building_faces):
            return self.vertices[np.unique(self.building_faces)]
        return self.vertices

    def pieces(self, index: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(vertices, faces, face colours) per part of instance index (-1: the building)."""
        def mine(k):
            return self.owner[k] < 0 if index < 0 else self.owner[k] == index
        return [(p.vertices, p.faces[mine(k)], p.face_rgba[mine(k)])
                for k, p in enumerate(self.parts) if mine(k).any()]

    def instance_faces(self, index: int) -> np.ndarray:
        """The triangles of instance index, into the concatenated vertices."""
        return np.concatenate([f + self.vertex_offsets[k] for k, p in enumerate(self.parts)
                               for f in [p.faces[self.owner[k] == index]] if len(f)])


def _add_building(root: mjcf.RootElement, scene: _Scene, rooms, wall_height: float) -> str:
    """Add the building's visual meshes and one light per room; return its collision boxes
    as XML (inserted before the lights once the scene is written)."""
    _add_visuals(root, root.worldbody, "building", scene.pieces(-1), np.zeros(3), 0.5 * wall_height)
    building_boxes = ""
    if len(scene.building_faces):
        voxels = _surface_voxels(scene.vertices, scene.building_faces, BUILDING_PITCH)
        if voxels is not None:
            origin, shape, cells = voxels
            runs = _filled_runs(cells, shape, int(round(MAX_FILLED_GAP / BUILDING_PITCH)))
            del cells
            building_boxes = _box_geoms_xml(origin, _voxel_boxes(runs), BUILDING_PITCH)
    for i, room in enumerate(rooms):
        centre = np.asarray(room.polygon, float).mean(axis=0)
        root.worldbody.add("light", name=f"light_{i}",
                           pos=[float(centre[0]), float(centre[1]), wall_height - 0.1],
                           dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.48], specular=[0.05, 0.05, 0.05],
                           attenuation=[0.6, 0.08, 0.0], castshadow=False)
    return building_boxes


def _add_instance(root: mjcf.RootElement, scene: _Scene, index: int, label: _Label, rooms,
                  params: DecompositionParams, labels_path: Path) -> ObjectInstance:
    """A labelled instance as a body (visual meshes and convex collision pieces)."""
    faces = scene.instance_faces(index)
    points = scene.vertices[np.unique(faces)]
    bbox_min, bbox_max = points.min(axis=0), points.max(axis=0)
    footprint, yaw = _footprint(points[:, :2])
    centre = footprint.mean(axis=0)
    position = np.array(_r((centre[0], centre[1], bbox_min[2])))
    prefix = f"obj{index:03d}"
    body = root.worldbody.add("body", name=prefix, pos=[float(v) for v in position])
    geoms = _add_visuals(root, body, prefix, scene.pieces(index), position, None)
    mesh = _clean_mesh(scene.vertices, faces)
    if mesh is None or not geoms:
        raise RimbenchError(f"{labels_path}: instance {label.id!r} has too few triangles "
                            f"to be an object (needs at least 4 vertices)")
    mesh.apply_translation(-position)
    for i, piece in enumerate(_instance_collision(mesh, params)):
        name = f"{prefix}_col{i}"
        common = dict(group=COLLISION_GROUP, contype=WORLD_CONTYPE,
                      conaffinity=WORLD_CONAFFINITY, rgba=list(COLLISION_RGBA))
        if isinstance(piece, trimesh.Trimesh):
            body.add("geom", name=name, type="mesh", mesh=_mesh_asset(root, name, piece), **common)
        else:
            body.add("geom", name=name, type="box", pos=[float(v) for v in piece[0]],
                     size=[float(v) for v in piece[1]], **common)
    return ObjectInstance(
        instance_id=index, category=label.category, kind=label.id, variant=0,
        room_id=_room_of(centre, rooms), position=tuple(position), yaw=round(float(yaw), 6),
        bbox_min=_r(bbox_min), bbox_max=_r(bbox_max),
        footprint=tuple(_r(p) for p in footprint), geoms=tuple(geoms))
