"""Procedural furniture assets for the 21 MP3D ObjectNav categories and unlabeled clutter.

Every asset is built from simple solids (boxes, rounded boxes, cylinders, ellipsoids, convex
hulls, revolved profiles and a few manifold booleans) at real-world sizes in metres.

Asset frame: origin at the centre of the footprint on the floor, z = 0 is the bottom, +x is
the FRONT (the side a person uses: sofa seat side, toilet bowl side, tv screen, the open
side of a shower or a bath), z up; lengths of long objects (sofa, table, bath, counter run,
bench) run along y, beds and treadmills run along x (head / console at -x). On-wall objects
(picture, wall tv, towel) have their back on the plane x = -size[0] / 2.

Determinism: (kind, variant, seed) seeds numpy's default_rng through sha256, never hash().
``variant`` selects the shape family; ``seed`` jitters dimensions and colours.

Collision: parts flagged convex become their own convex hull. Non-convex parts (bowls,
basins, tubs, foliage, clothes piles) are *canonical* meshes that depend only on
(kind, variant); the seed's jitter is an axis-aligned scale + offset applied to the canonical
mesh and to its CoACD pieces alike (affine maps keep convex pieces convex), so the shipped
decomposition cache (scenes/assets/coacd) covers every seed. Tiny decorative parts (handles,
knobs, picture paint patches) have no collision of their own; a few groups (books on a
shelf) get one hull for the group.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import trimesh
from trimesh.transformations import rotation_matrix

from rimbench.errors import RimbenchError
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.scenes.convex import DecompositionParams, convex_parts

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class AssetPart:
    mesh: trimesh.Trimesh  # visual mesh, in the asset frame (metres)
    rgba: RGBA
    name: str  # e.g. "bowl", "tank", "seat"
    convex: bool  # True if this part is already convex (box, cylinder...)


@dataclass(frozen=True)
class Asset:
    category: str | None  # one of MP3D_CATEGORIES, or None for unlabeled clutter
    kind: str
    variant: int
    parts: tuple[AssetPart, ...]
    collision: tuple[trimesh.Trimesh, ...]  # convex pieces, asset frame

    @property
    def bounds(self) -> np.ndarray:
        lo = np.min([p.mesh.bounds[0] for p in self.parts], axis=0)
        hi = np.max([p.mesh.bounds[1] for p in self.parts], axis=0)
        return np.stack([lo, hi])

    @property
    def size(self) -> np.ndarray:
        b = self.bounds
        return b[1] - b[0]

    @property
    def triangle_count(self) -> int:
        return int(sum(len(p.mesh.faces) for p in self.parts))


# --------------------------------------------------------------------------------------
# geometry helpers (all return watertight meshes)

_SPHERE1 = trimesh.creation.icosphere(subdivisions=1).vertices.copy()


def _box(ext, c=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=np.asarray(ext, dtype=float))
    m.apply_translation(np.asarray(c, dtype=float))
    return m


def _box_lohi(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return _box(hi - lo, (lo + hi) / 2)


def _cyl(r, h, c=(0.0, 0.0, 0.0), n=16) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=float(r), height=float(h), sections=n)
    m.apply_translation(np.asarray(c, dtype=float))
    return m


def _rod(p0, p1, r, n=10) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=float(r), segment=np.array([p0, p1], dtype=float), sections=n)


def _ell(radii, c=(0.0, 0.0, 0.0), sub=2) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(subdivisions=sub)
    return trimesh.Trimesh(s.vertices * np.asarray(radii, float) + np.asarray(c, float), s.faces.copy())


def _hull(points) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, dtype=float))


def _rbox(ext, r, c=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    ext = np.asarray(ext, float)
    r = float(min(r, 0.49 * ext.min()))
    half = ext / 2 - r
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * half
    pts = (corners[:, None, :] + _SPHERE1[None, :, :] * r).reshape(-1, 3)
    return _hull(pts + np.asarray(c, float))


def _pillow(ext, c=(0.0, 0.0, 0.0), edge=0.3, n=9) -> trimesh.Trimesh:
    """Lens-shaped cushion: thick in the middle, thin at the rim (convex)."""
    ex, ey, ez = (float(e) for e in ext)
    u = np.linspace(-1, 1, n)
    uu, vv = np.meshgrid(u, u)
    f = np.sqrt(np.clip((1 - np.abs(uu) ** 4) * (1 - np.abs(vv) ** 4), 0, 1))
    t = ez / 2 * (edge + (1 - edge) * f)
    x, y = (uu * ex / 2).ravel(), (vv * ey / 2).ravel()
    pts = np.concatenate([np.c_[x, y, t.ravel()], np.c_[x, y, -t.ravel()]])
    return _hull(pts + np.asarray(c, float))


def _revolve(profile, n=24) -> trimesh.Trimesh:
    m = trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=n)
    m = trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)
    if m.volume < 0:
        m.invert()
    return m


def _frustum(r0, r1, h, c=(0.0, 0.0, 0.0), n=20) -> trimesh.Trimesh:
    m = _revolve([[0, 0], [r0, 0], [r1, h], [0, h]], n)
    m.apply_translation(np.asarray(c, float))
    return m


def _rotate(m: trimesh.Trimesh, angle: float, axis, point=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m.apply_transform(rotation_matrix(angle, np.asarray(axis, float), np.asarray(point, float)))
    return m


def _union(meshes) -> trimesh.Trimesh:
    m = trimesh.boolean.union(list(meshes), engine="manifold")
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


def _difference(a, b) -> trimesh.Trimesh:
    m = trimesh.boolean.difference([a, b], engine="manifold")
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


def _stable_seed(*items) -> int:
    text = "\x1f".join(str(i) for i in items).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "little")


def _canon_rng(kind: str, variant: int) -> np.random.Generator:
    return np.random.default_rng(_stable_seed("canonical", kind, variant))


# --------------------------------------------------------------------------------------
# palettes

WOODS = [(0.55, 0.37, 0.22), (0.70, 0.53, 0.35), (0.36, 0.23, 0.14), (0.84, 0.72, 0.55), (0.25, 0.17, 0.11)]
FABRICS = [
    (0.45, 0.47, 0.52), (0.30, 0.36, 0.50), (0.62, 0.55, 0.46), (0.55, 0.25, 0.22),
    (0.28, 0.40, 0.30), (0.75, 0.72, 0.66), (0.20, 0.20, 0.22), (0.60, 0.45, 0.25),
]
BRIGHT = [(0.80, 0.30, 0.25), (0.90, 0.70, 0.20), (0.25, 0.50, 0.75), (0.35, 0.65, 0.45), (0.70, 0.40, 0.65), (0.95, 0.95, 0.90)]
PAINTED = [(0.92, 0.92, 0.90), (0.80, 0.82, 0.80), (0.30, 0.35, 0.40), (0.60, 0.66, 0.62), (0.15, 0.15, 0.16)]
CERAMIC = (0.94, 0.94, 0.93)
CHROME = (0.78, 0.79, 0.82)
METAL = (0.45, 0.46, 0.48)
BLACK = (0.06, 0.06, 0.07)
SCREEN = (0.04, 0.06, 0.10)
GLASS = (0.72, 0.86, 0.90)
GREENS = [(0.18, 0.42, 0.16), (0.25, 0.50, 0.20), (0.12, 0.33, 0.15), (0.33, 0.52, 0.22)]
POTS = [(0.72, 0.38, 0.24), (0.90, 0.90, 0.88), (0.20, 0.20, 0.22), (0.45, 0.50, 0.55), (0.60, 0.55, 0.45)]
STONE = [(0.62, 0.58, 0.52), (0.50, 0.47, 0.44), (0.72, 0.66, 0.58)]
SOIL = (0.25, 0.17, 0.10)


# --------------------------------------------------------------------------------------
# builder


@dataclass
class _Part:
    name: str
    mesh: trimesh.Trimesh
    rgba: RGBA
    convex: bool
    collide: bool = True
    canon: trimesh.Trimesh | None = None
    matrix: np.ndarray | None = None


class _B:
    def __init__(self, kind: str, variant: int, seed: int):
        self.rng = np.random.default_rng(_stable_seed("asset", kind, variant, seed))
        self.parts: list[_Part] = []
        self.colliders: list[trimesh.Trimesh] = []

    # random helpers
    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def i(self, lo: int, hi: int) -> int:
        """Integer in [lo, hi] inclusive."""
        return int(self.rng.integers(lo, hi + 1))

    def col(self, base, amt: float = 0.04, alpha: float = 1.0) -> RGBA:
        rgb = np.clip(np.asarray(base[:3], float) + self.rng.uniform(-amt, amt, 3), 0.0, 1.0)
        return (float(rgb[0]), float(rgb[1]), float(rgb[2]), float(alpha))

    def pick(self, palette, amt: float = 0.04, alpha: float = 1.0) -> RGBA:
        return self.col(palette[int(self.rng.integers(len(palette)))], amt, alpha)

    # parts
    def add(self, name: str, mesh: trimesh.Trimesh, rgba: RGBA) -> None:
        """A convex part (its convex hull is its collision)."""
        self.parts.append(_Part(name, mesh, rgba, True))

    def decor(self, name: str, mesh: trimesh.Trimesh, rgba: RGBA) -> None:
        """A small convex decorative part without collision of its own."""
        self.parts.append(_Part(name, mesh, rgba, True, collide=False))

    def shape(self, name: str, canon: trimesh.Trimesh, rgba: RGBA, scale=(1.0, 1.0, 1.0), offset=(0.0, 0.0, 0.0)) -> None:
        """A non-convex part: canonical mesh, scaled per axis then moved (decomposed once)."""
        m = np.diag([*np.asarray(scale, float), 1.0])
        m[:3, 3] = np.asarray(offset, float)
        mesh = canon.copy()
        mesh.apply_transform(m)
        self.parts.append(_Part(name, mesh, rgba, False, canon=canon, matrix=m))

    def collider(self, meshes) -> None:
        """One collision hull around a group of decor parts."""
        pts = np.concatenate([np.asarray(m.vertices) for m in meshes])
        self.colliders.append(_hull(pts))


def _finish(b: _B, category: str | None, kind: str, variant: int, params: DecompositionParams) -> Asset:
    lo = np.min([p.mesh.bounds[0] for p in b.parts], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in b.parts], axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    t = np.eye(4)
    t[:3, 3] = shift
    counts: dict[str, int] = {}
    for p in b.parts:
        counts[p.name] = counts.get(p.name, 0) + 1
    seen: dict[str, int] = {}
    parts = []
    collision = []
    for p in b.parts:
        mesh = trimesh.Trimesh(np.asarray(p.mesh.vertices) + shift, np.asarray(p.mesh.faces), process=False)
        name = p.name
        if counts[name] > 1:
            k = seen.get(name, 0)
            seen[name] = k + 1
            name = f"{name}_{k}"
        parts.append(AssetPart(mesh=mesh, rgba=tuple(float(c) for c in p.rgba), name=name, convex=p.convex))
        if not p.collide:
            continue
        if p.convex:
            collision.append(trimesh.convex.convex_hull(mesh.vertices))
        else:
            full = t @ p.matrix
            for piece in convex_parts(p.canon, params):
                piece.apply_transform(full)
                collision.append(piece)
    for c in b.colliders:
        collision.append(trimesh.Trimesh(np.asarray(c.vertices) + shift, np.asarray(c.faces), process=False))
    return Asset(category=category, kind=kind, variant=variant, parts=tuple(parts), collision=tuple(collision))


# --------------------------------------------------------------------------------------
# shared furniture pieces


def _legs4(b: _B, x0, x1, y0, y1, h, w, rgba, round_legs=False, taper=1.0):
    for x in (x0, x1):
        for y in (y0, y1):
            if round_legs:
                b.add("leg", _frustum(w / 2 * taper, w / 2, h, (x, y, 0.0), n=10), rgba)
            else:
                b.add("leg", _box((w, w, h), (x, y, h / 2)), rgba)


def _knob(b: _B, x, y, z, rgba, r=0.015):
    b.decor("handle", _rod((x, y, z), (x + 0.025, y, z), r, n=8), rgba)


def _bar_handle(b: _B, x, y, z, length, rgba, vertical=True):
    d = np.array([0, 0, length / 2]) if vertical else np.array([0, length / 2, 0])
    p = np.array([x + 0.03, y, z])
    b.decor("handle", _rod(p - d, p + d, 0.007, n=8), rgba)


def _drawer_grid(b: _B, x_front, y0, y1, z0, z1, rows, cols, front_rgba, handle_rgba, knobs=False, gap=0.006):
    """Drawer/door fronts on the plane x = x_front (they stick out 0.02 m)."""
    hrow = (z1 - z0) / rows
    wcol = (y1 - y0) / cols
    for r in range(rows):
        for c in range(cols):
            ya, yb = y0 + c * wcol + gap / 2, y0 + (c + 1) * wcol - gap / 2
            za, zb = z0 + r * hrow + gap / 2, z0 + (r + 1) * hrow - gap / 2
            b.add("drawer", _box_lohi((x_front, ya, za), (x_front + 0.02, yb, zb)), front_rgba)
            yc, zc = (ya + yb) / 2, za + 0.65 * (zb - za)
            if knobs:
                _knob(b, x_front + 0.02, yc, zc, handle_rgba)
            else:
                _bar_handle(b, x_front + 0.02, yc, zc, min(0.5 * (yb - ya), 0.25), handle_rgba, vertical=False)


def _doors(b: _B, x_front, y0, y1, z0, z1, n, rgba, handle_rgba, glass=False, gap=0.004):
    w = (y1 - y0) / n
    for k in range(n):
        ya, yb = y0 + k * w + gap / 2, y0 + (k + 1) * w - gap / 2
        b.add("door", _box_lohi((x_front, ya, z0), (x_front + 0.02, yb, z1)), rgba)
        # handle next to the meeting edge (pairs) or on the right
        yh = yb - 0.04 if (k % 2 == 0) else ya + 0.04
        _bar_handle(b, x_front + 0.02, yh, z0 + 0.55 * (z1 - z0) if z1 - z0 > 1.0 else (z0 + z1) / 2,
                    min(0.3, 0.4 * (z1 - z0)), handle_rgba)


def _upholstered(b: _B, length, depth, height, n_seats, fabric, leg_rgba, seat_h=0.44, arm_w=None, arm_h=None,
                 back_t=0.2, leg_h=0.1, chaise: float = 0.0):
    """Sofa / armchair: base, back, two arms, seat cushions, back cushions, legs. Length along y."""
    arm_w = arm_w if arm_w is not None else b.u(0.14, 0.22)
    arm_h = arm_h if arm_h is not None else min(height - 0.12, seat_h + b.u(0.15, 0.22))
    x0, x1 = -depth / 2, depth / 2
    y0, y1 = -length / 2, length / 2
    cush_t = 0.14
    base_top = seat_h - cush_t
    darker = tuple(float(c) * 0.85 for c in fabric[:3]) + (1.0,)
    b.add("base", _rbox((depth - back_t + 0.02, length - 2 * arm_w + 0.02, base_top - leg_h),
                        0.02, (x0 + back_t + (depth - back_t) / 2 - 0.01, 0.0, leg_h + (base_top - leg_h) / 2)), darker)
    b.add("back", _rbox((back_t, length, height - leg_h), 0.04, (x0 + back_t / 2, 0.0, leg_h + (height - leg_h) / 2)), fabric)
    for s in (-1, 1):
        yc = s * (length / 2 - arm_w / 2)
        b.add("arm", _rbox((depth - 0.02, arm_w, arm_h - leg_h), 0.05, (0.01, yc, leg_h + (arm_h - leg_h) / 2)), fabric)
    inner = length - 2 * arm_w
    w = inner / n_seats
    cd = depth - back_t - 0.02
    for k in range(n_seats):
        yc = y0 + arm_w + (k + 0.5) * w
        b.add("seat_cushion", _rbox((cd, w - 0.01, cush_t), 0.04, (x1 - cd / 2 - 0.01, yc, base_top + cush_t / 2)), fabric)
        bh = min(height - seat_h - 0.02, 0.5)
        bc = _rbox((0.16, w - 0.02, bh), 0.06, (0.0, 0.0, 0.0))
        _rotate(bc, -0.2, (0, 1, 0))
        bc.apply_translation((x0 + back_t + 0.07, yc, seat_h + bh / 2 + 0.01))
        b.add("back_cushion", bc, fabric)
    if chaise > 0:
        # chaise extends the seat forward at the +y end (inside the arm)
        yc = y1 - arm_w - w / 2
        b.add("chaise_base", _rbox((chaise, w, base_top - leg_h), 0.02, (x1 + chaise / 2 - 0.01, yc, leg_h + (base_top - leg_h) / 2)), darker)
        b.add("chaise_cushion", _rbox((chaise, w - 0.01, cush_t), 0.04, (x1 + chaise / 2 - 0.01, yc, base_top + cush_t / 2)), fabric)
        b.add("leg", _cyl(0.025, leg_h, (x1 + chaise - 0.08, yc, leg_h / 2), n=10), leg_rgba)
    lw = 0.05
    _legs4(b, x0 + 0.06, x1 - 0.06, y0 + 0.06, y1 - 0.06, leg_h, lw, leg_rgba, round_legs=True, taper=0.7)


def _pot(b: _B, r_top, h, rgba, x=0.0, y=0.0):
    r_bot = r_top * b.u(0.68, 0.8)
    b.add("pot", _frustum(r_bot, r_top, h * 0.92, (x, y, 0.0), n=20), rgba)
    b.add("pot_rim", _frustum(r_top * 1.06, r_top * 1.06, h * 0.08, (x, y, h * 0.92), n=20), rgba)
    b.decor("soil", _cyl(r_top * 0.98, 0.012, (x, y, h - 0.02), n=20), (*SOIL, 1.0))


# --------------------------------------------------------------------------------------
# canonical non-convex meshes (depend only on kind and variant; cached per process)


@functools.lru_cache(maxsize=None)
def _canon_toilet_bowl(variant: int) -> trimesh.Trimesh:
    # radius 0.19 at the rim, rim at z = 0.40, hollow bowl on a foot
    prof = [[0, 0], [0.11, 0], [0.12, 0.12], [0.16, 0.26], [0.19, 0.36], [0.19, 0.40], [0.165, 0.40],
            [0.15, 0.34], [0.09, 0.25], [0.045, 0.21], [0, 0.21]]
    if variant == 1:  # back-to-wall: fuller foot
        prof = [[0, 0], [0.16, 0], [0.17, 0.14], [0.185, 0.3], [0.19, 0.40], [0.165, 0.40], [0.15, 0.34],
                [0.09, 0.25], [0.045, 0.21], [0, 0.21]]
    return _revolve(prof, 24)


@functools.lru_cache(maxsize=None)
def _canon_ring(r_in: float, r_out: float, h: float) -> trimesh.Trimesh:
    return _revolve([[r_in, 0], [r_out, 0], [r_out, h], [r_in, h], [r_in, 0]], 24)


@functools.lru_cache(maxsize=None)
def _canon_round_basin() -> trimesh.Trimesh:
    # radius 0.25 at the rim, 0.16 high
    return _revolve([[0, 0], [0.12, 0], [0.22, 0.06], [0.25, 0.14], [0.25, 0.16], [0.215, 0.16],
                     [0.195, 0.09], [0.10, 0.045], [0, 0.04]], 24)


@functools.lru_cache(maxsize=None)
def _canon_vessel_basin() -> trimesh.Trimesh:
    # radius 0.2, 0.14 high bowl
    return _revolve([[0, 0], [0.08, 0], [0.17, 0.05], [0.2, 0.14], [0.185, 0.14], [0.155, 0.06], [0.07, 0.02], [0, 0.02]], 24)


@functools.lru_cache(maxsize=None)
def _canon_box_basin() -> trimesh.Trimesh:
    # 0.45 (x) by 0.6 (y) by 0.16, walls 0.025, bottom 0.03
    outer = _rbox((0.45, 0.6, 0.16), 0.03, (0, 0, 0.08))
    inner = _rbox((0.40, 0.55, 0.2), 0.04, (0, 0, 0.03 + 0.1))
    return _difference(outer, inner)


@functools.lru_cache(maxsize=None)
def _canon_tub(variant: int) -> trimesh.Trimesh:
    """Hollow bath tubs, 0.75 (x) by 1.7 (y) by 0.55 (z)."""
    if variant == 1:  # freestanding oval, revolved then scaled by the builder
        return _revolve([[0, 0], [0.26, 0], [0.34, 0.12], [0.375, 0.55], [0.345, 0.55], [0.31, 0.16],
                         [0.24, 0.06], [0, 0.06]], 28)
    if variant == 2:  # rounded freestanding rectangle
        outer = _rbox((0.75, 1.7, 0.55), 0.12, (0, 0, 0.275))
        inner = _rbox((0.63, 1.58, 0.6), 0.15, (0, 0, 0.07 + 0.3))
        return _difference(outer, inner)
    outer = _box((0.75, 1.7, 0.55), (0, 0, 0.275))
    inner = _rbox((0.6, 1.56, 0.6), 0.1, (0.02, 0, 0.08 + 0.3))
    return _difference(outer, inner)


@functools.lru_cache(maxsize=None)
def _canon_foliage(variant: int) -> trimesh.Trimesh:
    """Plant foliage in a unit-ish frame: base of the foliage at z = 0, centred on the z axis."""
    rng = _canon_rng("plant", variant)
    blobs = []
    if variant == 0:  # bushy floor plant, ~0.6 wide, 0.6 tall
        for k in range(9):
            a = 2 * np.pi * k / 9 + rng.uniform(-0.3, 0.3)
            rr = rng.uniform(0.05, 0.16)
            z = rng.uniform(0.15, 0.45)
            blobs.append(_ell((rng.uniform(0.12, 0.17), rng.uniform(0.12, 0.17), rng.uniform(0.12, 0.16)),
                              (rr * np.cos(a), rr * np.sin(a), z), sub=1))
        blobs.append(_ell((0.15, 0.15, 0.16), (0, 0, 0.5), sub=1))
        blobs.append(_ell((0.12, 0.12, 0.12), (0, 0, 0.12), sub=1))
    elif variant == 1:  # tree crown, ~0.8 wide, 0.7 tall
        for k in range(8):
            a = 2 * np.pi * k / 8 + rng.uniform(-0.3, 0.3)
            rr = rng.uniform(0.15, 0.25)
            blobs.append(_ell((rng.uniform(0.16, 0.22),) * 2 + (rng.uniform(0.14, 0.2),),
                              (rr * np.cos(a), rr * np.sin(a), rng.uniform(0.2, 0.45)), sub=1))
        blobs.append(_ell((0.24, 0.24, 0.22), (0, 0, 0.45), sub=1))
    elif variant == 2:  # snake plant: upright blade leaves, ~0.35 wide, 0.8 tall
        for k in range(9):
            a = 2 * np.pi * k / 9 + rng.uniform(-0.2, 0.2)
            h = rng.uniform(0.55, 0.8)
            w = rng.uniform(0.035, 0.05)
            leaf = _hull([[-w, 0, 0], [w, 0, 0], [-w * 1.3, 0, h * 0.45], [w * 1.3, 0, h * 0.45], [0, 0, h],
                          [0, 0.012, h * 0.4], [0, -0.012, h * 0.4], [0, 0.012, 0], [0, -0.012, 0]])
            _rotate(leaf, rng.uniform(0.05, 0.25), (0, 1, 0))
            _rotate(leaf, a, (0, 0, 1))
            leaf.apply_translation((0.04 * np.cos(a), 0.04 * np.sin(a), 0))
            blobs.append(leaf)
    else:  # small table plant: leafy mound, ~0.3 wide, 0.22 tall
        for k in range(7):
            a = 2 * np.pi * k / 7 + rng.uniform(-0.3, 0.3)
            leaf = _ell((0.09, 0.045, 0.02), (0.07, 0, 0.0), sub=1)
            _rotate(leaf, -rng.uniform(0.3, 0.8), (0, 1, 0))
            _rotate(leaf, a, (0, 0, 1))
            leaf.apply_translation((0, 0, rng.uniform(0.05, 0.12)))
            blobs.append(leaf)
        blobs.append(_ell((0.07, 0.07, 0.09), (0, 0, 0.09), sub=1))
    m = _union(blobs)
    m.apply_translation((0, 0, -m.bounds[0, 2]))
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


@functools.lru_cache(maxsize=None)
def _canon_clothes_pile() -> trimesh.Trimesh:
    rng = _canon_rng("clothes", 0)
    blobs = []
    for k in range(7):
        c = (rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.03, 0.1))
        blob = _ell((rng.uniform(0.12, 0.22), rng.uniform(0.08, 0.16), rng.uniform(0.03, 0.06)), c, sub=1)
        _rotate(blob, rng.uniform(0, np.pi), (0, 0, 1), c)
        blobs.append(blob)
    m = _union(blobs)
    m.apply_translation((0, 0, -m.bounds[0, 2]))
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


@functools.lru_cache(maxsize=None)
def _canon_beanbag() -> trimesh.Trimesh:
    body = _ell((0.42, 0.42, 0.22), (0.03, 0, 0.22), sub=2)
    back = _ell((0.2, 0.36, 0.3), (-0.22, 0, 0.42), sub=2)
    m = _union([body, back])
    m.apply_translation((0, 0, -m.bounds[0, 2]))
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


@functools.lru_cache(maxsize=None)
def _canon_bin() -> trimesh.Trimesh:
    # open waste bin, radius 0.14, 0.32 tall
    return _revolve([[0, 0], [0.12, 0], [0.14, 0.32], [0.13, 0.32], [0.11, 0.015], [0, 0.015]], 20)


@functools.lru_cache(maxsize=None)
def _canon_vase(variant: int) -> trimesh.Trimesh:
    if variant == 0:  # tall floor vase, 0.7
        prof = [[0, 0], [0.09, 0], [0.15, 0.2], [0.14, 0.42], [0.07, 0.6], [0.065, 0.66], [0.09, 0.7], [0.07, 0.7],
                [0.05, 0.64], [0.05, 0.62], [0, 0.62]]
    else:  # squat urn, 0.45
        prof = [[0, 0], [0.1, 0], [0.18, 0.12], [0.19, 0.22], [0.13, 0.36], [0.12, 0.45], [0.1, 0.45], [0.1, 0.38],
                [0, 0.38]]
    return _revolve(prof, 20)
