"""Procedural furniture assets for the 21 MP3D ObjectNav categories and unlabeled clutter.

Every asset is built from simple solids (boxes, rounded boxes, cylinders, ellipsoids, convex
hulls, revolved profiles and a few manifold booleans) at real-world sizes in metres. The
non-convex canonical meshes are shipped data (rimbench.scenes.canonical): a house build runs
no boolean, so its content does not depend on the installed manifold3d.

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

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

from rimbench.errors import RimbenchError
from rimbench.scenes.canonical import shipped
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.scenes.convex import BuildTarget, DecompositionParams, convex_parts
from rimbench.scenes.exact import (affine, cos, cylinder, icosphere, matmul4, revolve, rod, rotation,
                                   signed_volume, sin, transformed)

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

_SPHERE1 = icosphere(1).vertices.copy()


def _box(ext, c=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=np.asarray(ext, dtype=float))
    m.apply_translation(np.asarray(c, dtype=float))
    return m


def _box_lohi(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return _box(hi - lo, (lo + hi) / 2)


def _cyl(r, h, c=(0.0, 0.0, 0.0), n=16) -> trimesh.Trimesh:
    m = cylinder(float(r), float(h), n)
    m.apply_translation(np.asarray(c, dtype=float))
    return m


def _rod(p0, p1, r, n=10) -> trimesh.Trimesh:
    return rod(p0, p1, float(r), n)


def _ell(radii, c=(0.0, 0.0, 0.0), sub=2) -> trimesh.Trimesh:
    s = icosphere(sub)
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
    m = revolve(profile, n)
    m = trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)
    if signed_volume(m) < 0:
        m.invert()
    return m


def _frustum(r0, r1, h, c=(0.0, 0.0, 0.0), n=20) -> trimesh.Trimesh:
    m = _revolve([[0, 0], [r0, 0], [r1, h], [0, h]], n)
    m.apply_translation(np.asarray(c, float))
    return m


def _rotate(m: trimesh.Trimesh, angle: float, axis, point=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m.vertices = affine(m.vertices, rotation(angle, axis, point))
    return m


def _boolean(operation: str, meshes) -> trimesh.Trimesh:
    # Only canonical builders use booleans, and only when the shipped store lacks their mesh.
    import manifold3d  # noqa: F401  (ImportError here: the 'assets' extra is not installed)

    m = getattr(trimesh.boolean, operation)(list(meshes), engine="manifold")
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


def _union(meshes) -> trimesh.Trimesh:
    return _boolean("union", meshes)


def _difference(a, b) -> trimesh.Trimesh:
    return _boolean("difference", [a, b])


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
        mesh = transformed(canon, m)
        self.parts.append(_Part(name, mesh, rgba, False, canon=canon, matrix=m))

    def collider(self, meshes) -> None:
        """One collision hull around a group of decor parts."""
        pts = np.concatenate([np.asarray(m.vertices) for m in meshes])
        self.colliders.append(_hull(pts))


def _finish(b: _B, category: str | None, kind: str, variant: int, params: DecompositionParams,
            build: BuildTarget | None) -> Asset:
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
            full = matmul4(t, p.matrix)
            collision.extend(transformed(piece, full) for piece in convex_parts(p.canon, params, build))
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
# canonical non-convex meshes (depend only on kind and variant): read from the shipped store
# (rimbench.scenes.canonical), so no boolean runs when a house is built


@shipped
def _canon_toilet_bowl(variant: int) -> trimesh.Trimesh:
    # radius 0.19 at the rim, rim at z = 0.40, hollow bowl on a foot
    prof = [[0, 0], [0.11, 0], [0.12, 0.12], [0.16, 0.26], [0.19, 0.36], [0.19, 0.40], [0.165, 0.40],
            [0.15, 0.34], [0.09, 0.25], [0.045, 0.21], [0, 0.21]]
    if variant == 1:  # back-to-wall: fuller foot
        prof = [[0, 0], [0.16, 0], [0.17, 0.14], [0.185, 0.3], [0.19, 0.40], [0.165, 0.40], [0.15, 0.34],
                [0.09, 0.25], [0.045, 0.21], [0, 0.21]]
    return _revolve(prof, 24)


@shipped
def _canon_ring(r_in: float, r_out: float, h: float) -> trimesh.Trimesh:
    return _revolve([[r_in, 0], [r_out, 0], [r_out, h], [r_in, h], [r_in, 0]], 24)


@shipped
def _canon_round_basin() -> trimesh.Trimesh:
    # radius 0.25 at the rim, 0.16 high
    return _revolve([[0, 0], [0.12, 0], [0.22, 0.06], [0.25, 0.14], [0.25, 0.16], [0.215, 0.16],
                     [0.195, 0.09], [0.10, 0.045], [0, 0.04]], 24)


@shipped
def _canon_vessel_basin() -> trimesh.Trimesh:
    # radius 0.2, 0.14 high bowl
    return _revolve([[0, 0], [0.08, 0], [0.17, 0.05], [0.2, 0.14], [0.185, 0.14], [0.155, 0.06], [0.07, 0.02], [0, 0.02]], 24)


@shipped
def _canon_box_basin() -> trimesh.Trimesh:
    # 0.45 (x) by 0.6 (y) by 0.16, walls 0.025, bottom 0.03
    outer = _rbox((0.45, 0.6, 0.16), 0.03, (0, 0, 0.08))
    inner = _rbox((0.40, 0.55, 0.2), 0.04, (0, 0, 0.03 + 0.1))
    return _difference(outer, inner)


@shipped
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


@shipped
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
                              (rr * cos(a), rr * sin(a), z), sub=1))
        blobs.append(_ell((0.15, 0.15, 0.16), (0, 0, 0.5), sub=1))
        blobs.append(_ell((0.12, 0.12, 0.12), (0, 0, 0.12), sub=1))
    elif variant == 1:  # tree crown, ~0.8 wide, 0.7 tall
        for k in range(8):
            a = 2 * np.pi * k / 8 + rng.uniform(-0.3, 0.3)
            rr = rng.uniform(0.15, 0.25)
            blobs.append(_ell((rng.uniform(0.16, 0.22),) * 2 + (rng.uniform(0.14, 0.2),),
                              (rr * cos(a), rr * sin(a), rng.uniform(0.2, 0.45)), sub=1))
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
            leaf.apply_translation((0.04 * cos(a), 0.04 * sin(a), 0))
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


@shipped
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


@shipped
def _canon_beanbag() -> trimesh.Trimesh:
    body = _ell((0.42, 0.42, 0.22), (0.03, 0, 0.22), sub=2)
    back = _ell((0.2, 0.36, 0.3), (-0.22, 0, 0.42), sub=2)
    m = _union([body, back])
    m.apply_translation((0, 0, -m.bounds[0, 2]))
    return trimesh.Trimesh(np.round(m.vertices, 7), m.faces, process=True)


@shipped
def _canon_bin() -> trimesh.Trimesh:
    # open waste bin, radius 0.14, 0.32 tall
    return _revolve([[0, 0], [0.12, 0], [0.14, 0.32], [0.13, 0.32], [0.11, 0.015], [0, 0.015]], 20)


@shipped
def _canon_vase(variant: int) -> trimesh.Trimesh:
    if variant == 0:  # tall floor vase, 0.7
        prof = [[0, 0], [0.09, 0], [0.15, 0.2], [0.14, 0.42], [0.07, 0.6], [0.065, 0.66], [0.09, 0.7], [0.07, 0.7],
                [0.05, 0.64], [0.05, 0.62], [0, 0.62]]
    else:  # squat urn, 0.45
        prof = [[0, 0], [0.1, 0], [0.18, 0.12], [0.19, 0.22], [0.13, 0.36], [0.12, 0.45], [0.1, 0.45], [0.1, 0.38],
                [0, 0.38]]
    return _revolve(prof, 20)


# --------------------------------------------------------------------------------------
# category builders: each takes (builder, variant) and adds parts in any frame (floor z=0)


def _chair(b: _B, v: int):
    if v == 1:  # office chair on a five-star base
        fab = b.pick([(0.1, 0.1, 0.12), (0.2, 0.25, 0.35), (0.35, 0.35, 0.38), (0.5, 0.15, 0.12)])
        seat_h = b.u(0.45, 0.52)
        w = b.u(0.48, 0.54)
        rr = b.u(0.3, 0.34)
        for k in range(5):
            a = 2 * np.pi * k / 5
            end = (rr * cos(a), rr * sin(a), 0.06)
            b.add("base", _rod((0, 0, 0.08), end, 0.018, n=8), (*BLACK, 1.0))
            b.add("caster", _ell((0.028, 0.014, 0.028), (end[0], end[1], 0.028), sub=1), (*BLACK, 1.0))
        b.add("column", _cyl(0.025, seat_h - 0.14, (0, 0, 0.07 + (seat_h - 0.14) / 2), n=12), (*CHROME, 1.0))
        b.add("mechanism", _box((0.2, 0.2, 0.05), (0, 0, seat_h - 0.085)), (*BLACK, 1.0))
        b.add("seat", _rbox((w, w, 0.08), 0.03, (0.02, 0, seat_h - 0.03)), fab)
        bh = b.u(0.45, 0.56)
        back = _rbox((0.07, w * 0.92, bh), 0.03)
        _rotate(back, -0.15, (0, 1, 0))
        back.apply_translation((-w / 2 + 0.02, 0, seat_h + 0.1 + bh / 2))
        b.add("back", back, fab)
        b.add("back_post", _box((0.03, 0.06, 0.3), (-w / 2 + 0.02, 0, seat_h + 0.05)), (*BLACK, 1.0))
        for s in (-1, 1):
            y = s * (w / 2 - 0.01)
            b.add("arm_post", _box((0.03, 0.03, 0.2), (0.0, y, seat_h + 0.1)), (*BLACK, 1.0))
            b.add("arm_pad", _rbox((0.25, 0.06, 0.03), 0.01, (0.02, y, seat_h + 0.21)), (*BLACK, 1.0))
        return
    wood = b.pick(WOODS)
    w = b.u(0.42, 0.5)
    d = b.u(0.45, 0.52)
    seat_h = b.u(0.44, 0.47)
    top = b.u(0.84, 0.98)
    lw = b.u(0.032, 0.042)
    if v == 0:  # wooden dining chair with slatted back
        t = 0.035
        _legs4(b, -d / 2 + lw / 2, d / 2 - lw / 2, -w / 2 + lw / 2, w / 2 - lw / 2, seat_h - t, lw, wood)
        b.add("seat", _box((d, w, t), (0, 0, seat_h - t / 2)), wood)
        for s in (-1, 1):
            b.add("back_post", _box((lw, lw, top - seat_h), (-d / 2 + lw / 2, s * (w / 2 - lw / 2), (top + seat_h) / 2)), wood)
        b.add("top_rail", _box((0.025, w, 0.08), (-d / 2 + lw / 2, 0, top - 0.04)), wood)
        n = 3
        for k in range(n):
            y = -w / 2 + lw + (k + 1) * (w - 2 * lw) / (n + 1)
            b.add("slat", _box((0.015, 0.04, top - seat_h - 0.1), (-d / 2 + lw / 2, y, (seat_h + top - 0.08) / 2)), wood)
        for s in (-1, 1):
            b.add("stretcher", _box((d - lw, 0.02, 0.025), (0, s * (w / 2 - lw / 2), 0.18)), wood)
    else:  # upholstered chair with tapered round legs
        fab = b.pick(FABRICS)
        _legs4(b, -d / 2 + 0.04, d / 2 - 0.04, -w / 2 + 0.04, w / 2 - 0.04, seat_h - 0.07, 0.04, wood, round_legs=True, taper=0.6)
        b.add("seat", _rbox((d, w, 0.09), 0.03, (0, 0, seat_h - 0.045)), fab)
        back = _rbox((0.07, w, top - seat_h + 0.05), 0.03)
        _rotate(back, -0.1, (0, 1, 0))
        back.apply_translation((-d / 2 + 0.05, 0, (top + seat_h) / 2 - 0.01))
        b.add("back", back, fab)


def _table(b: _B, v: int):
    wood = b.pick(WOODS)
    if v == 1:  # round pedestal table
        dia = b.u(0.9, 1.2)
        h = b.u(0.73, 0.77)
        t = b.u(0.03, 0.045)
        b.add("top", _cyl(dia / 2, t, (0, 0, h - t / 2), n=32), wood)
        b.add("pedestal", _cyl(b.u(0.045, 0.07), h - t - 0.05, (0, 0, 0.05 + (h - t - 0.05) / 2), n=16), wood)
        b.add("foot", _frustum(dia * 0.3, dia * 0.22, 0.05, n=24), wood)
        return
    if v == 3:  # desk with a drawer pedestal and a side panel
        L, D, h = b.u(1.2, 1.6), b.u(0.6, 0.75), b.u(0.74, 0.76)
        t = 0.03
        body = b.pick(PAINTED + WOODS)
        b.add("top", _box((D, L, t), (0, 0, h - t / 2)), wood)
        b.add("side_panel", _box((D - 0.04, 0.025, h - t), (0, -L / 2 + 0.03, (h - t) / 2)), body)
        pw = min(0.42, L * 0.3)
        y0 = L / 2 - pw - 0.01
        b.add("pedestal", _box((D - 0.06, pw, h - t), (-0.02, y0 + pw / 2, (h - t) / 2)), body)
        _drawer_grid(b, D / 2 - 0.05, y0, y0 + pw, 0.02, h - t - 0.01, 3, 1, body, (*CHROME, 1.0))
        b.add("modesty_panel", _box((0.02, L - pw - 0.06, 0.35), (-D / 2 + 0.04, -pw / 2 + 0.0, h - t - 0.2)), body)
        return
    if v == 2:  # low coffee table with a shelf
        L, D, h = b.u(1.0, 1.3), b.u(0.5, 0.7), b.u(0.4, 0.47)
    else:  # rectangular dining table
        L, D, h = b.u(1.4, 2.0), b.u(0.8, 1.0), b.u(0.73, 0.77)
    t = b.u(0.03, 0.045)
    lw = b.u(0.05, 0.07)
    b.add("top", _box((D, L, t), (0, 0, h - t / 2)), wood)
    ix, iy = D / 2 - 0.05 - lw / 2, L / 2 - 0.07 - lw / 2
    _legs4(b, -ix, ix, -iy, iy, h - t, lw, wood)
    b.add("apron", _box((0.02, 2 * iy, 0.08), (ix, 0, h - t - 0.04)), wood)
    b.add("apron", _box((0.02, 2 * iy, 0.08), (-ix, 0, h - t - 0.04)), wood)
    if v == 2:
        b.add("shelf", _box((2 * ix, 2 * iy, 0.02), (0, 0, 0.12)), wood)


def _picture(b: _B, v: int):
    frame = b.pick([(0.1, 0.08, 0.06), (0.75, 0.6, 0.3), (0.9, 0.9, 0.88), (0.35, 0.22, 0.12), (0.05, 0.05, 0.05)])
    if v == 0:
        w, h = b.u(0.7, 1.2), 0.0
        h = w * b.u(0.6, 0.75)
    elif v == 1:
        h = b.u(0.6, 1.0)
        w = h * b.u(0.65, 0.8)
    else:
        w = b.u(0.3, 0.5)
        h = w * b.u(0.95, 1.05)
    d = b.u(0.025, 0.045)
    fw = b.u(0.03, 0.06)
    b.add("frame", _box((d, w, fw), (0, 0, h - fw / 2)), frame)
    b.add("frame", _box((d, w, fw), (0, 0, fw / 2)), frame)
    b.add("frame", _box((d, fw, h - 2 * fw), (0, -w / 2 + fw / 2, h / 2)), frame)
    b.add("frame", _box((d, fw, h - 2 * fw), (0, w / 2 - fw / 2, h / 2)), frame)
    cw, ch = w - 2 * fw, h - 2 * fw
    xc = -d / 2 + d * 0.35  # canvas set back from the frame lip
    cd = d * 0.7
    if v == 2:  # mat + photo
        b.add("mat", _box((cd, cw, ch), (xc, 0, h / 2)), (0.95, 0.95, 0.93, 1.0))
        b.add("photo", _box((0.003, cw * 0.62, ch * 0.62), (xc + cd / 2 + 0.0015, 0, h / 2)), b.pick(BRIGHT + FABRICS, 0.1))
        return
    base = b.pick(BRIGHT + FABRICS, 0.1)
    b.add("canvas", _box((cd, cw, ch), (xc, 0, h / 2)), base)
    front = xc + cd / 2 + 0.0015
    if v == 0:  # landscape: sky, land and a sun
        b.add("paint", _box((0.003, cw, ch * 0.45), (front, 0, fw + ch * 0.775)), b.col((0.55, 0.7, 0.88), 0.08))
        b.add("paint", _box((0.003, cw, ch * 0.3), (front, 0, fw + ch * 0.15)), b.pick(GREENS, 0.08))
        b.add("paint", _rotate(_cyl(ch * 0.08, 0.003, (0, 0, 0), n=16),
            np.pi / 2, (0, 1, 0)).apply_translation((front, cw * b.u(-0.3, 0.3), fw + ch * 0.8)),
            b.col((0.95, 0.85, 0.3), 0.05))
    else:  # abstract blocks
        for k in range(3):
            bw, bh = cw * b.u(0.2, 0.5), ch * b.u(0.15, 0.4)
            y = b.u(-cw / 2 + bw / 2, cw / 2 - bw / 2)
            z = fw + b.u(bh / 2, ch - bh / 2)
            b.add("paint", _box((0.003 + 0.001 * k, bw, bh), (front + 0.0005 * k, y, z)), b.pick(BRIGHT, 0.1))


def _cabinet(b: _B, v: int):
    body = b.pick(PAINTED + WOODS)
    handle = (*CHROME, 1.0) if b.u(0, 1) < 0.6 else (*BLACK, 1.0)
    if v == 0:  # tall two-door cabinet / wardrobe
        W, D, H = b.u(0.8, 1.2), b.u(0.5, 0.6), b.u(1.8, 2.1)
        b.add("plinth", _box((D - 0.06, W - 0.04, 0.08), (-0.03, 0, 0.04)), b.col(np.asarray(body[:3]) * 0.6, 0.0))
        b.add("carcass", _box((D - 0.02, W, H - 0.08 - 0.03), (-0.01, 0, 0.08 + (H - 0.11) / 2)), body)
        b.add("cornice", _box((D + 0.01, W + 0.03, 0.03), (0, 0, H - 0.015)), body)
        _doors(b, D / 2 - 0.02, -W / 2 + 0.005, W / 2 - 0.005, 0.085, H - 0.035, 2, body, handle)
    elif v == 1:  # low sideboard on legs with three doors
        W, D, H = b.u(1.2, 1.8), b.u(0.4, 0.5), b.u(0.7, 0.9)
        leg = b.u(0.1, 0.18)
        _legs4(b, -D / 2 + 0.05, D / 2 - 0.07, -W / 2 + 0.05, W / 2 - 0.05, leg, 0.035, (*BLACK, 1.0), round_legs=True, taper=0.7)
        b.add("carcass", _box((D - 0.02, W, H - leg), (-0.01, 0, leg + (H - leg) / 2)), body)
        _doors(b, D / 2 - 0.02, -W / 2 + 0.01, W / 2 - 0.01, leg + 0.01, H - 0.01, 3, body, handle)
    else:  # display cabinet with glass doors and shelves
        W, D, H = b.u(0.6, 0.9), b.u(0.38, 0.45), b.u(1.6, 1.9)
        t = 0.02
        b.add("back_panel", _box((t, W, H), (-D / 2 + t / 2, 0, H / 2)), body)
        for s in (-1, 1):
            b.add("side", _box((D - 0.02, t, H), (-0.01, s * (W / 2 - t / 2), H / 2)), body)
        b.add("base", _box((D - 0.02, W - 2 * t, 0.1), (-0.01, 0, 0.05)), body)
        b.add("top", _box((D, W + 0.02, 0.03), (0, 0, H - 0.015)), body)
        n = 4
        for k in range(1, n):
            z = 0.1 + k * (H - 0.13) / n
            b.add("shelf", _box((D - 0.04, W - 2 * t, 0.018), (-0.02, 0, z)), body)
            for j in range(2):
                b.decor("item", _cyl(0.04, 0.15, (-0.05, -W / 4 + j * W / 2, z + 0.084), n=12), b.pick(BRIGHT + [CERAMIC], 0.1))
        for s in (-1, 1):
            b.add("glass_door", _box((0.01, W / 2 - 0.005, H - 0.14), (D / 2 - 0.015, s * W / 4, 0.1 + (H - 0.13) / 2)),
                  (*GLASS, 0.3))
            _bar_handle(b, D / 2 - 0.01, s * 0.03, H / 2, 0.15, handle)


def _cushion(b: _B, v: int):
    fab = b.pick(FABRICS + BRIGHT, 0.06)
    if v == 0:
        s = b.u(0.4, 0.5)
        b.add("cushion", _pillow((s, s, b.u(0.12, 0.18)), (0, 0, 0)), fab)
    elif v == 1:
        b.add("cushion", _pillow((b.u(0.28, 0.34), b.u(0.45, 0.55), b.u(0.1, 0.14)), (0, 0, 0)), fab)
    elif v == 2:  # round cushion
        r = b.u(0.18, 0.23)
        t = b.u(0.08, 0.12)
        a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        pts = [np.c_[r * cos(a), r * sin(a), np.full(24, z)] for z in (-t / 2, t / 2)]
        pts.append(np.array([[0, 0, t * 0.85], [0, 0, -t * 0.85]]))
        b.add("cushion", _hull(np.concatenate(pts)), fab)
    else:  # large square floor cushion with a tuft button
        s = b.u(0.55, 0.7)
        t = b.u(0.12, 0.16)
        b.add("cushion", _pillow((s, s, t), (0, 0, 0), edge=0.55), fab)
        b.decor("button", _cyl(0.02, 0.01, (0, 0, t / 2), n=10), b.col(np.asarray(fab[:3]) * 0.7, 0.0))


def _sofa(b: _B, v: int):
    fab = b.pick(FABRICS, 0.05)
    leg = b.pick(WOODS + [BLACK, CHROME])
    D, H = b.u(0.85, 1.0), b.u(0.78, 0.92)
    if v == 0:
        _upholstered(b, b.u(1.95, 2.3), D, H, 3, fab, leg)
    elif v == 1:
        _upholstered(b, b.u(1.62, 1.78), D, H, 2, fab, leg)
    else:  # L-shaped sectional with a chaise
        _upholstered(b, b.u(2.2, 2.55), D, H, 3, fab, leg, chaise=b.u(0.55, 0.7))


def _bed(b: _B, v: int):
    wood = b.pick(WOODS)
    sheet = b.pick([(0.95, 0.95, 0.93), (0.85, 0.88, 0.92), (0.9, 0.86, 0.8)], 0.03)
    duvet = b.pick(FABRICS + BRIGHT, 0.06)
    if v == 1:
        L, W = b.u(1.95, 2.05), b.u(0.9, 1.0)
    elif v == 2:
        L, W = b.u(2.05, 2.15), b.u(1.8, 2.0)
    else:
        L, W = b.u(2.0, 2.12), b.u(1.4, 1.6)
    frame_top = b.u(0.3, 0.38)
    mat_t = b.u(0.2, 0.26)
    hb_t = 0.06 if v != 2 else 0.12
    hb_h = b.u(0.9, 1.1) if v != 2 else b.u(1.15, 1.35)
    x0 = -L / 2
    # frame: side rails, foot rail, legs and a slatted base
    rail_h = 0.18
    for s in (-1, 1):
        b.add("side_rail", _box((L - hb_t, 0.04, rail_h), (hb_t / 2, s * (W / 2 - 0.02), frame_top - rail_h / 2)), wood)
    b.add("foot_rail", _box((0.04, W, rail_h + 0.05), (L / 2 - 0.02, 0, frame_top - (rail_h - 0.05) / 2)), wood)
    b.add("base", _box((L - hb_t - 0.04, W - 0.08, 0.04), (hb_t / 2 - 0.02, 0, frame_top - 0.1)), wood)
    for x in (x0 + hb_t + 0.03, L / 2 - 0.03):
        for s in (-1, 1):
            b.add("leg", _box((0.05, 0.05, frame_top - rail_h), (x, s * (W / 2 - 0.03), (frame_top - rail_h) / 2)), wood)
    if v == 2:  # padded headboard
        b.add("headboard", _rbox((hb_t, W + 0.1, hb_h), 0.05, (x0 + hb_t / 2, 0, hb_h / 2)), duvet)
    else:
        b.add("headboard", _box((hb_t, W + 0.04, hb_h), (x0 + hb_t / 2, 0, hb_h / 2)), wood)
    mz = frame_top - 0.08
    b.add("mattress", _rbox((L - hb_t - 0.02, W - 0.04, mat_t), 0.05, (hb_t / 2, 0, mz + mat_t / 2)), sheet)
    top = mz + mat_t
    dl = (L - hb_t) * b.u(0.62, 0.72)
    b.add("duvet", _rbox((dl, W + 0.02, 0.22), 0.04, (L / 2 - dl / 2 - 0.01, 0, top - 0.07)), duvet)
    n_p = 1 if v == 1 else 2
    pw = (W - 0.12) / n_p
    for k in range(n_p):
        y = -W / 2 + 0.06 + (k + 0.5) * pw
        p = _pillow((0.4, pw - 0.04, 0.13), (0, 0, 0))
        _rotate(p, -0.25, (0, 1, 0))
        p.apply_translation((x0 + hb_t + 0.24, y, top + 0.07))
        b.add("pillow", p, sheet)


def _chest_of_drawers(b: _B, v: int):
    body = b.pick(WOODS + PAINTED)
    front = body if b.u(0, 1) < 0.6 else b.pick(PAINTED + WOODS)
    handle = b.pick([CHROME, BLACK, (0.75, 0.6, 0.3)], 0.02)
    if v == 0:
        W, D, H, rows, cols, plinth = b.u(1.0, 1.4), b.u(0.45, 0.55), b.u(0.75, 0.95), 3, 2, 0.08
    elif v == 1:
        W, D, H, rows, cols, plinth = b.u(0.7, 0.9), b.u(0.42, 0.5), b.u(1.1, 1.35), 5, 1, 0.08
    else:  # nightstand on legs
        W, D, H, rows, cols, plinth = b.u(0.4, 0.55), b.u(0.35, 0.45), b.u(0.5, 0.65), 2, 1, b.u(0.12, 0.18)
    t = 0.025
    if v == 2:
        _legs4(b, -D / 2 + 0.03, D / 2 - 0.05, -W / 2 + 0.03, W / 2 - 0.03, plinth, 0.03, body)
    else:
        b.add("plinth", _box((D - 0.06, W - 0.04, plinth), (-0.03, 0, plinth / 2)), b.col(np.asarray(body[:3]) * 0.7, 0.0))
    b.add("carcass", _box((D - 0.02, W, H - plinth - t), (-0.01, 0, plinth + (H - plinth - t) / 2)), body)
    b.add("top", _box((D + 0.01, W + 0.02, t), (0, 0, H - t / 2)), body)
    _drawer_grid(b, D / 2 - 0.02, -W / 2 + 0.01, W / 2 - 0.01, plinth + 0.01, H - t - 0.01, rows, cols, front, handle,
                 knobs=(v != 0))


def _plant(b: _B, v: int):
    pot = b.pick(POTS, 0.05)
    leaf = b.pick(GREENS, 0.05)
    can = _canon_foliage(v)
    cw, ch = can.extents[0], can.extents[2]
    if v == 0:  # bushy floor plant
        r, ph = b.u(0.15, 0.2), b.u(0.3, 0.4)
        _pot(b, r, ph, pot)
        s = b.u(0.85, 1.15)
        sz = b.u(0.85, 1.2)
        b.shape("foliage", can, leaf, (s, s, sz), (0, 0, ph - 0.06))
    elif v == 1:  # small tree: trunk + crown
        r, ph = b.u(0.17, 0.22), b.u(0.35, 0.45)
        _pot(b, r, ph, pot)
        trunk_h = b.u(0.6, 0.9)
        b.add("trunk", _frustum(0.03, 0.02, trunk_h, (0, 0, ph - 0.02), n=10), b.col((0.4, 0.3, 0.2), 0.05))
        s = b.u(0.85, 1.15)
        b.shape("foliage", can, leaf, (s, s, b.u(0.9, 1.2)), (0, 0, ph + trunk_h - 0.2))
    elif v == 2:  # snake plant
        r, ph = b.u(0.12, 0.16), b.u(0.25, 0.35)
        _pot(b, r, ph, pot)
        s = b.u(0.9, 1.1)
        b.shape("foliage", can, b.col((0.2, 0.4, 0.18), 0.05), (s, s, b.u(0.85, 1.2)), (0, 0, ph - 0.03))
    else:  # small table plant
        r, ph = b.u(0.06, 0.085), b.u(0.09, 0.13)
        _pot(b, r, ph, pot)
        s = b.u(0.85, 1.15)
        b.shape("foliage", can, leaf, (s, s, s), (0, 0, ph - 0.02))
    del cw, ch


def _faucet(b: _B, x, z, reach=0.12, height=0.15, y=0.0):
    c = (*CHROME, 1.0)
    b.add("faucet", _cyl(0.018, height, (x, y, z + height / 2), n=10), c)
    b.add("spout", _rod((x, y, z + height - 0.015), (x + reach, y, z + height - 0.03), 0.012, n=8), c)
    b.decor("tap_handle", _rod((x - 0.02, y, z + height + 0.01), (x - 0.06, y, z + height + 0.03), 0.008, n=8), c)


def _sink(b: _B, v: int):
    white = b.col(CERAMIC, 0.02)
    if v == 0:  # pedestal sink
        W, D, H = b.u(0.5, 0.6), b.u(0.42, 0.5), b.u(0.82, 0.88)
        basin = _canon_round_basin()
        bz = H - 0.16
        b.shape("basin", basin, white, (D / 0.5, W / 0.5, 1.0), (0, 0, bz))
        b.add("pedestal", _frustum(0.11, 0.075, bz + 0.03, (-0.03, 0, 0), n=16), white)
        b.add("tap_deck", _box((0.08, W * 0.5, 0.04), (-D / 2 + 0.05, 0, H - 0.02)), white)
        _faucet(b, -D / 2 + 0.05, H, reach=0.1)
    elif v == 1:  # vanity cabinet with a vessel basin
        W, D, H = b.u(0.6, 1.0), b.u(0.46, 0.55), b.u(0.78, 0.85)
        body = b.pick(WOODS + PAINTED)
        t = 0.03
        b.add("plinth", _box((D - 0.06, W - 0.04, 0.08), (-0.03, 0, 0.04)), b.col(np.asarray(body[:3]) * 0.6, 0.0))
        b.add("carcass", _box((D - 0.04, W, H - 0.08 - t), (-0.02, 0, 0.08 + (H - 0.08 - t) / 2)), body)
        _doors(b, D / 2 - 0.04, -W / 2 + 0.005, W / 2 - 0.005, 0.085, H - t - 0.005, 2, body, (*CHROME, 1.0))
        b.add("countertop", _box((D, W + 0.01, t), (0, 0, H - t / 2)), b.pick(STONE + [CERAMIC], 0.04))
        s = b.u(0.9, 1.1)
        b.shape("basin", _canon_vessel_basin(), white, (s, s, 1.0), (0.02, 0, H))
        _faucet(b, -D / 2 + 0.06, H, reach=0.16, height=0.26)
    else:  # rectangular basin on a chrome console
        W, D, H = b.u(0.55, 0.7), b.u(0.42, 0.5), b.u(0.82, 0.88)
        b.shape("basin", _canon_box_basin(), white, (D / 0.45, W / 0.6, 1.0), (0, 0, H - 0.16))
        c = (*CHROME, 1.0)
        for s in (-1, 1):
            b.add("console_leg", _cyl(0.015, H - 0.16, (D / 2 - 0.05, s * (W / 2 - 0.05), (H - 0.16) / 2), n=10), c)
            b.add("console_rail", _rod((-D / 2 + 0.03, s * (W / 2 - 0.05), 0.35), (D / 2 - 0.05, s * (W / 2 - 0.05), 0.35), 0.012), c)
        b.add("towel_rail", _rod((D / 2 - 0.05, -W / 2 + 0.05, 0.35), (D / 2 - 0.05, W / 2 - 0.05, 0.35), 0.012), c)
        b.add("trap", _cyl(0.02, 0.25, (-0.05, 0, H - 0.16 - 0.125), n=10), c)
        _faucet(b, -D / 2 + 0.05, H, reach=0.1)


def _toilet(b: _B, v: int):
    white = b.col(CERAMIC, 0.02)
    seat_col = white if b.u(0, 1) < 0.75 else b.pick([(0.1, 0.1, 0.1), (0.7, 0.55, 0.35)], 0.03)
    bowl_len = b.u(0.48, 0.53)
    bowl_w = b.u(0.34, 0.38)
    rim = b.u(0.38, 0.42)
    sx, sy, sz = bowl_len / 0.38, bowl_w / 0.38, rim / 0.40
    if v == 1:  # back-to-wall pan with a boxed-in concealed cistern
        tank_d, tank_w, tank_top = b.u(0.16, 0.2), b.u(0.4, 0.48), b.u(0.78, 0.84)
        unit = b.col(b.pick(WOODS + PAINTED)[:3], 0.0)
        b.add("tank", _box((tank_d, tank_w, tank_top), (tank_d / 2, 0, tank_top / 2)), unit)
        b.add("flush_plate", _box((0.01, 0.2, 0.14), (tank_d + 0.005, 0, tank_top - 0.22)), (*CHROME, 1.0))
        bx = tank_d + bowl_len / 2 - 0.02
    else:
        tank_d = b.u(0.16, 0.21)
        tank_w = b.u(0.36, 0.44) if v == 0 else b.u(0.34, 0.4)
        tank_top = b.u(0.74, 0.8) if v == 0 else b.u(0.8, 0.84)
        t_bot = rim - 0.02
        b.add("tank", _rbox((tank_d, tank_w, tank_top - t_bot), 0.025, (tank_d / 2, 0, (tank_top + t_bot) / 2)), white)
        b.decor("flush_button", _cyl(0.02, 0.012, (tank_d / 2, 0, tank_top + 0.006), n=12), (*CHROME, 1.0))
        bx = tank_d + bowl_len / 2 - 0.05
        b.add("deck", _rbox((bowl_len * 0.45, bowl_w * 0.55, rim - 0.22), 0.04, (tank_d + 0.06, 0, 0.2 + (rim - 0.22) / 2)), white)
    b.shape("bowl", _canon_toilet_bowl(1 if v == 1 else 0), white, (sx, sy, sz), (bx, 0, 0))
    b.shape("seat", _canon_ring(0.125, 0.19, 0.025), seat_col, (sx, sy, 1.0), (bx, 0, rim))
    # lid raised and leaning back against the tank / wall
    lid_len = min(bowl_len * 0.85, (0.84 - rim - 0.03) / cos(0.2))
    a = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    ring = np.c_[np.zeros(20), 0.19 * sy * cos(a), lid_len / 2 * (1 + sin(a))]
    lid = _hull(np.concatenate([ring, ring + [0.02, 0, 0]]))
    _rotate(lid, -0.2, (0, 1, 0))
    lid.apply_translation((tank_d + 0.01 + (0.1 if v == 1 else 0.0) - lid.bounds[0, 0] - 0.0, 0, rim + 0.03))
    b.add("lid", lid, seat_col)


def _stool(b: _B, v: int):
    wood = b.pick(WOODS)
    if v == 0:  # bar stool with footrest
        H, r = b.u(0.65, 0.78), b.u(0.17, 0.2)
        b.add("seat", _cyl(r, 0.045, (0, 0, H - 0.0225), n=24), wood)
        top_r, bot_r = r * 0.7, r * 1.15
        pts = []
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            p0 = (top_r * cos(a), top_r * sin(a), H - 0.045)
            p1 = (bot_r * cos(a), bot_r * sin(a), 0.0)
            b.add("leg", _rod(p0, p1, 0.018, n=8), wood)
            f = 0.28 / H
            pts.append(np.asarray(p1) * (1 - f) + np.asarray(p0) * f)
        for k in range(4):
            b.add("footrest", _rod(pts[k], pts[(k + 1) % 4], 0.011, n=8), (*METAL, 1.0))
    elif v == 1:  # low three-legged stool
        H, r = b.u(0.42, 0.5), b.u(0.15, 0.19)
        b.add("seat", _cyl(r, 0.04, (0, 0, H - 0.02), n=24), wood)
        for k in range(3):
            a = k * 2 * np.pi / 3
            b.add("leg", _rod((0.6 * r * cos(a), 0.6 * r * sin(a), H - 0.04), (1.05 * r * cos(a), 1.05 * r * sin(a), 0), 0.018, n=8), wood)
    elif v == 2:  # square padded stool
        H, w = b.u(0.42, 0.5), b.u(0.36, 0.45)
        fab = b.pick(FABRICS)
        _legs4(b, -w / 2 + 0.03, w / 2 - 0.03, -w / 2 + 0.03, w / 2 - 0.03, H - 0.08, 0.035, wood)
        b.add("seat", _rbox((w, w, 0.09), 0.03, (0, 0, H - 0.045)), fab)
    else:  # swivel bar stool with a chrome column
        H, r = b.u(0.62, 0.8), b.u(0.17, 0.2)
        fab = b.pick(FABRICS + [BLACK])
        b.add("base", _frustum(0.22, 0.2, 0.025, n=24), (*CHROME, 1.0))
        b.add("column", _cyl(0.025, H - 0.1, (0, 0, 0.025 + (H - 0.1) / 2), n=12), (*CHROME, 1.0))
        b.add("footrest", _cyl(0.16, 0.015, (0, 0, 0.3), n=20), (*CHROME, 1.0))
        b.add("seat", _pillow((2 * r, 2 * r, 0.08), (0, 0, H - 0.04), edge=0.6), fab)


def _towel(b: _B, v: int):
    cloth = b.pick(BRIGHT + FABRICS + [(0.95, 0.95, 0.93)], 0.05)
    metal = (*CHROME, 1.0)
    if v in (0, 1):  # towel hanging over a wall bar
        bar_w = b.u(0.5, 0.7) if v == 0 else b.u(0.35, 0.45)
        drop = b.u(0.45, 0.65) if v == 0 else b.u(0.28, 0.38)
        tw = bar_w - 0.1 if v == 0 else bar_w - 0.06
        out = 0.08  # bar axis distance from the wall (wall plane at x = 0)
        zt = drop + 0.03
        for s in (-1, 1):
            b.add("bracket", _rod((0, s * bar_w / 2, zt), (out, s * bar_w / 2, zt), 0.012, n=8), metal)
            b.add("wall_plate", _rotate(_cyl(0.025, 0.01, (0, 0, 0), n=12), np.pi / 2, (0, 1, 0))
                  .apply_translation((0.005, s * bar_w / 2, zt)), metal)
        b.add("bar", _rod((out, -bar_w / 2, zt), (out, bar_w / 2, zt), 0.01, n=10), metal)
        th = 0.012
        b.add("towel_top", _rod((out, -tw / 2, zt), (out, tw / 2, zt), 0.022, n=12), cloth)
        b.add("towel_front", _box((th, tw, drop), (out + 0.016, 0, zt - drop / 2)), cloth)
        b.add("towel_back", _box((th, tw, drop * 0.75), (out - 0.016, 0, zt - drop * 0.75 / 2)), cloth)
    else:  # folded stack (sits on a shelf, counter or bath edge)
        w, d = b.u(0.28, 0.35), b.u(0.22, 0.28)
        z = 0.0
        for k in range(b.i(2, 4)):
            t = b.u(0.045, 0.06)
            dx, dy = b.u(-0.01, 0.01), b.u(-0.01, 0.01)
            b.add("towel", _rbox((d, w, t), 0.015, (dx, dy, z + t / 2)), cloth if k % 2 == 0 else b.pick(BRIGHT + FABRICS, 0.05))
            z += t


def _tv_monitor(b: _B, v: int):
    frame = b.pick([BLACK, (0.15, 0.15, 0.16), (0.6, 0.6, 0.62)], 0.02)
    screen = (*SCREEN, 1.0)
    if v == 2:  # computer monitor on a desk stand
        W = b.u(0.5, 0.7)
        Hs = W * 9 / 16 + 0.03
        d = 0.04
        zc = b.u(0.12, 0.18) + Hs / 2
        b.add("base", _rbox((0.2, 0.24, 0.015), 0.005, (0.0, 0, 0.0075)), frame)
        b.add("neck", _box((0.025, 0.05, zc), (-0.04, 0, zc / 2)), frame)
        b.add("panel", _box((d, W, Hs), (0, 0, zc)), frame)
        b.add("screen", _box((0.004, W - 0.02, Hs - 0.03), (d / 2 + 0.002, 0, zc + 0.005)), screen)
        return
    W = b.u(0.9, 1.45)
    Hs = W * 9 / 16 + 0.04
    d = b.u(0.04, 0.07)
    if v == 1:  # wall-mounted: bracket against the wall
        b.add("wall_bracket", _box((0.03, 0.3, 0.25), (-0.015, 0, Hs / 2)), (*METAL, 1.0))
        b.add("panel", _box((d, W, Hs), (d / 2, 0, Hs / 2)), frame)
        b.add("screen", _box((0.004, W - 0.02, Hs - 0.04), (d + 0.002, 0, Hs / 2 + 0.005)), screen)
        return
    z0 = b.u(0.06, 0.1)
    b.add("panel", _box((d, W, Hs), (0, 0, z0 + Hs / 2)), frame)
    b.add("screen", _box((0.004, W - 0.02, Hs - 0.04), (d / 2 + 0.002, 0, z0 + Hs / 2 + 0.005)), screen)
    fd = b.u(0.2, 0.28)
    for s in (-1, 1):
        y = s * W * 0.38
        b.add("foot", _box((fd, 0.05, 0.015), (0.0, y, 0.0075)), frame)
        b.add("foot_post", _box((0.02, 0.04, z0 + 0.05), (-0.01, y, (z0 + 0.05) / 2)), frame)


def _shower(b: _B, v: int):
    glass = (*GLASS, 0.28)
    alu = (*CHROME, 1.0)
    tray = b.col(CERAMIC, 0.02)
    tile = b.pick([(0.88, 0.88, 0.86), (0.7, 0.75, 0.78), (0.55, 0.55, 0.52), (0.85, 0.8, 0.72)], 0.03)
    H = b.u(1.95, 2.1)
    if v == 1:
        X, Y = b.u(0.8, 0.9), b.u(1.2, 1.4)
    else:
        X = b.u(0.8, 0.95)
        Y = X * b.u(0.98, 1.1)
    th = b.u(0.04, 0.08)
    g = 0.008
    b.add("tray", _box((X, Y, th), (0, 0, th / 2)), tray)
    b.decor("drain", _cyl(0.04, 0.003, (0, 0, th + 0.0015), n=12), alu)
    b.add("back_panel", _box((0.02, Y, H - th), (-X / 2 + 0.01, 0, th + (H - th) / 2)), tile)
    if v == 2:  # corner cubicle: tiled side wall at -y, glass front and side with a door
        b.add("side_panel", _box((X - 0.02, 0.02, H - th), (0.01, -Y / 2 + 0.01, th + (H - th) / 2)), tile)
        b.add("glass_side", _box((X - 0.02, g, H - th - 0.05), (0.01, Y / 2 - g / 2, th + (H - th - 0.05) / 2)), glass)
        b.add("glass_front", _box((g, Y * 0.45, H - th - 0.05), (X / 2 - g / 2, -Y / 2 + 0.02 + Y * 0.225, th + (H - th - 0.05) / 2)), glass)
        b.add("glass_door", _box((g, Y * 0.5, H - th - 0.05), (X / 2 - 0.03, Y / 2 - Y * 0.25 - 0.01, th + (H - th - 0.05) / 2)), glass)
        b.add("frame_rail", _box((0.02, Y, 0.02), (X / 2 - 0.01, 0, H - 0.05)), alu)
    elif v == 1:  # walk-in: one fixed glass panel along most of the front
        b.add("glass_front", _box((g, Y * 0.65, H - th - 0.05), (X / 2 - g / 2, -Y / 2 + Y * 0.325, th + (H - th - 0.05) / 2)), glass)
        b.add("support_bar", _rod((X / 2, Y * 0.15, H - 0.1), (-X / 2 + 0.02, Y * 0.15, H - 0.1), 0.01), alu)
    else:  # square enclosure: glass on three sides, door at the front
        for s in (-1, 1):
            b.add("glass_side", _box((X - 0.02, g, H - th - 0.05), (0.01, s * (Y / 2 - g / 2), th + (H - th - 0.05) / 2)), glass)
        b.add("glass_door", _box((g, Y - 0.02, H - th - 0.05), (X / 2 - g / 2, 0, th + (H - th - 0.05) / 2)), glass)
        _bar_handle(b, X / 2, Y / 2 - 0.1, 1.05, 0.3, alu)
        b.add("frame_rail", _box((0.02, Y, 0.02), (X / 2 - 0.01, 0, H - 0.05)), alu)
    # riser, head, mixer on the back panel
    bx = -X / 2 + 0.02
    yh = 0.0 if v != 1 else -Y * 0.25
    b.add("riser", _rod((bx + 0.03, yh, 1.0), (bx + 0.03, yh, H - 0.12), 0.012), alu)
    b.add("arm", _rod((bx + 0.03, yh, H - 0.12), (bx + 0.3, yh, H - 0.12), 0.01), alu)
    b.add("head", _cyl(b.u(0.09, 0.13), 0.015, (bx + 0.3, yh, H - 0.14), n=20), alu)
    b.add("mixer", _box((0.05, 0.18, 0.08), (bx + 0.025, yh, 1.05)), alu)


def _bathtub(b: _B, v: int):
    white = b.col(CERAMIC, 0.02)
    L, W, H = b.u(1.5, 1.8), b.u(0.7, 0.8), b.u(0.5, 0.6)
    can = _canon_tub(v)
    if v == 1:  # freestanding oval tub on four feet
        feet = 0.08
        b.shape("tub", can, white, (W / 0.75, L / 0.75, (H - feet) / 0.55), (0, 0, feet))
        for sx in (-1, 1):
            for sy in (-1, 1):
                b.add("foot", _ell((0.04, 0.04, 0.05), (sx * W * 0.28, sy * L * 0.36, 0.045), sub=1), (*CHROME, 1.0))
        _faucet(b, 0, H - 0.02, reach=0.0, height=0.0001) if False else None
        b.add("faucet", _rod((0, -L / 2 - 0.0, H - 0.02), (0, -L / 2 + 0.12, H + 0.08), 0.015), (*CHROME, 1.0))
    elif v == 2:  # rounded freestanding tub on a plinth
        pl = 0.05
        b.add("plinth", _box((W * 0.7, L * 0.8, pl), (0, 0, pl / 2)), b.col((0.3, 0.3, 0.32), 0.03))
        b.shape("tub", can, white, (W / 0.75, L / 1.7, (H - pl) / 0.55), (0, 0, pl))
        b.add("faucet", _cyl(0.02, H + 0.35, (-W / 2 - 0.1, 0, (H + 0.35) / 2), n=10), (*CHROME, 1.0))
        b.add("spout", _rod((-W / 2 - 0.1, 0, H + 0.33), (-W / 2 + 0.08, 0, H + 0.3), 0.012), (*CHROME, 1.0))
    else:  # built-in tub with a front apron
        b.shape("tub", can, white, (W / 0.75, L / 1.7, H / 0.55), (0, 0, 0))
        b.add("faucet", _rod((-W / 2 + 0.05, -L / 2 + 0.25, H), (-W / 2 + 0.05, -L / 2 + 0.25, H + 0.12), 0.018), (*CHROME, 1.0))
        b.add("spout", _rod((-W / 2 + 0.05, -L / 2 + 0.25, H + 0.1), (-W / 2 + 0.18, -L / 2 + 0.25, H + 0.08), 0.012), (*CHROME, 1.0))


def _counter(b: _B, v: int):
    body = b.pick(PAINTED + WOODS)
    topc = b.pick(STONE + [(0.15, 0.15, 0.16), (0.9, 0.9, 0.88), (0.6, 0.45, 0.3)], 0.03)
    handle = (*CHROME, 1.0)
    H = b.u(0.88, 0.92)
    t = b.u(0.03, 0.04)
    kick = 0.1

    def run(x_back, depth, y0, y1, doors_at_x=True):
        b.add("plinth", _box_lohi((x_back, y0, 0), (x_back + depth - 0.06, y1, kick)), (0.2, 0.2, 0.2, 1.0))
        b.add("carcass", _box_lohi((x_back, y0, kick), (x_back + depth - 0.04, y1, H - t)), body)
        n = max(1, int(round((y1 - y0) / 0.6)))
        w = (y1 - y0) / n
        for k in range(n):
            ya = y0 + k * w
            if k % 3 == 1:
                _drawer_grid(b, x_back + depth - 0.04, ya, ya + w, kick + 0.005, H - t - 0.005, 3, 1, body, handle)
            else:
                _doors(b, x_back + depth - 0.04, ya, ya + w, kick + 0.005, H - t - 0.005, 1, body, handle)

    if v == 1:  # kitchen island with a breakfast overhang at -x
        L, D = b.u(1.2, 2.0), b.u(0.9, 1.05)
        run(-D / 2 + 0.3, D - 0.3, -L / 2 + 0.02, L / 2 - 0.02)
        b.add("end_panel", _box((0.3, 0.03, H - t), (-D / 2 + 0.15, -L / 2 + 0.035, (H - t) / 2)), body) if False else None
        b.add("countertop", _box((D, L, t), (0, 0, H - t / 2)), topc)
        return
    D = b.u(0.6, 0.65)
    if v == 2:  # L-shaped corner run: main run along y at the back, return along x at +y
        L, R = b.u(1.8, 2.6), b.u(1.2, 1.6)
        run(-R / 2, D, -L / 2, L / 2 - D)
        b.add("carcass", _box_lohi((-R / 2, L / 2 - D, kick), (R / 2, L / 2, H - t)), body)
        b.add("plinth", _box_lohi((-R / 2 + D, L / 2 - D + 0.06, 0), (R / 2 - 0.02, L / 2, kick)), (0.2, 0.2, 0.2, 1.0))
        nb = max(1, int(round((R - D) / 0.6)))
        for k in range(nb):
            xa = -R / 2 + D + k * (R - D) / nb
            b.add("door", _box_lohi((xa + 0.003, L / 2 - D - 0.02, kick + 0.005), (xa + (R - D) / nb - 0.003, L / 2 - D, H - t - 0.005)), body)
            _knob(b, xa + 0.5 * (R - D) / nb, L / 2 - D - 0.045, H - t - 0.1, handle) if False else \
                b.decor("handle", _rod((xa + 0.1, L / 2 - D - 0.03, H - t - 0.08), (xa + 0.25, L / 2 - D - 0.03, H - t - 0.08), 0.007, n=8), handle)
        b.add("countertop", _box_lohi((-R / 2, -L / 2, H - t), (-R / 2 + D + 0.02, L / 2, H)), topc)
        b.add("countertop", _box_lohi((-R / 2 + D + 0.02, L / 2 - D - 0.02, H - t), (R / 2, L / 2, H)), topc)
        return
    L = b.u(1.8, 3.0)
    run(-D / 2, D, -L / 2, L / 2)
    b.add("countertop", _box((D + 0.02, L, t), (0.01, 0, H - t / 2)), topc)
    if b.u(0, 1) < 0.5:  # hob
        b.decor("hob", _box((0.5, 0.58, 0.006), (0.02, L / 4, H + 0.003)), (0.05, 0.05, 0.06, 1.0))
    else:  # inset sink + faucet
        b.decor("sink", _box((0.42, 0.5, 0.004), (0.03, L / 4, H + 0.002)), (*CHROME, 1.0))
        _faucet(b, -D / 2 + 0.08, H, reach=0.18, height=0.25, y=L / 4)
    b.add("backsplash", _box((0.02, L, 0.1), (-D / 2 + 0.01, 0, H + 0.05)), topc)


def _fireplace(b: _B, v: int):
    soot = (0.06, 0.05, 0.05, 1.0)
    fire = b.col((0.95, 0.45, 0.1), 0.05)
    if v == 2:  # modern linear fireplace unit with a glass window
        W, H, D = b.u(1.4, 2.0), b.u(0.55, 0.75), b.u(0.3, 0.4)
        body = b.pick([(0.15, 0.15, 0.16), (0.9, 0.9, 0.88), (0.5, 0.5, 0.5)], 0.03)
        b.add("body", _box((D, W, H), (0, 0, H / 2)), body)
        b.add("window", _box((0.01, W * 0.8, H * 0.45), (D / 2 + 0.005, 0, H * 0.5)), (0.02, 0.02, 0.02, 1.0))
        b.decor("flames", _box((0.004, W * 0.7, H * 0.12), (D / 2 + 0.012, 0, H * 0.35)), fire)
        return
    stone = b.pick(STONE, 0.04) if v == 1 else b.pick(PAINTED[:2] + [(0.85, 0.8, 0.72)], 0.03)
    if v == 1:  # stone chimney breast with a timber beam
        W, H, D = b.u(1.4, 1.8), b.u(2.2, 2.5), b.u(0.4, 0.5)
        ow, oh = W * b.u(0.45, 0.55), b.u(0.6, 0.75)
    else:  # classic mantel surround
        W, H, D = b.u(1.2, 1.6), b.u(1.05, 1.25), b.u(0.22, 0.3)
        ow, oh = W * b.u(0.5, 0.6), H * b.u(0.6, 0.68)
    hearth_h = 0.04
    hd = D + b.u(0.2, 0.3)
    b.add("hearth", _box((hd, W + 0.1, hearth_h), (hd / 2 - D / 2, 0, hearth_h / 2)), b.pick(STONE, 0.04))
    jw = (W - ow) / 2
    for s in (-1, 1):
        b.add("jamb", _box((D, jw, H - hearth_h), (0, s * (ow / 2 + jw / 2), hearth_h + (H - hearth_h) / 2)), stone)
    b.add("lintel", _box((D, ow, H - hearth_h - oh), (0, 0, hearth_h + oh + (H - hearth_h - oh) / 2)), stone)
    b.add("firebox", _box((0.05, ow, oh), (-D / 2 + 0.025, 0, hearth_h + oh / 2)), soot)
    b.add("firebox_floor", _box((D - 0.06, ow, 0.02), (-0.03, 0, hearth_h + 0.01)), soot)
    if v == 1:
        b.add("mantel", _box((0.2, W * 0.9, 0.15), (D / 2 + 0.05, 0, hearth_h + oh + 0.25)), b.pick(WOODS, 0.04))
    else:
        b.add("mantel", _box((D + 0.08, W + 0.1, 0.05), (0.04, 0, H + 0.025)), stone)
    for k in range(2):
        b.add("log", _rod((-0.02 + 0.05 * k, -ow * 0.3, hearth_h + 0.06 + 0.05 * k), (0.02 - 0.05 * k, ow * 0.3, hearth_h + 0.06),
                          0.04, n=10), b.col((0.35, 0.22, 0.12), 0.04))
    b.decor("flames", _ell((0.06, ow * 0.25, oh * 0.18), (-0.03, 0, hearth_h + 0.1 + oh * 0.15), sub=1), fire)


def _gym_equipment(b: _B, v: int):
    dark = b.pick([BLACK, (0.2, 0.2, 0.22), (0.3, 0.32, 0.35)], 0.02)
    metal = (*METAL, 1.0)
    accent = b.pick([(0.8, 0.1, 0.1), (0.1, 0.3, 0.8), (0.9, 0.5, 0.1), (0.6, 0.6, 0.6)], 0.05)
    if v == 0:  # treadmill, console at -x
        L, W = b.u(1.7, 2.0), b.u(0.72, 0.85)
        dh = b.u(0.18, 0.24)
        H = b.u(1.3, 1.45)
        b.add("deck", _box((L, W, dh), (0, 0, dh / 2)), dark)
        b.add("belt", _box((L - 0.35, W - 0.2, 0.01), (0.1, 0, dh + 0.005)), (0.12, 0.12, 0.13, 1.0))
        b.add("motor_hood", _rbox((0.35, W, dh + 0.1), 0.05, (-L / 2 + 0.175, 0, (dh + 0.1) / 2)), accent)
        cx = -L / 2 + 0.3
        for s in (-1, 1):
            b.add("upright", _rod((-L / 2 + 0.15, s * (W / 2 - 0.05), dh), (cx, s * (W / 2 - 0.05), H - 0.15), 0.03), metal)
            b.add("handrail", _rod((cx, s * (W / 2 - 0.05), H - 0.3), (cx + 0.4, s * (W / 2 - 0.05), H - 0.3), 0.02), metal)
        console = _box((0.12, W - 0.05, 0.3))
        _rotate(console, 0.5, (0, 1, 0))
        console.apply_translation((cx, 0, H - 0.15))
        b.add("console", console, dark)
    elif v == 1:  # weight bench with a barbell rack at -x
        L = b.u(1.2, 1.35)
        bar_len = b.u(1.5, 1.8)
        ph = b.u(0.43, 0.47)
        b.add("pad", _rbox((L, 0.3, 0.08), 0.03, (0.05, 0, ph - 0.04)), b.pick([BLACK, (0.5, 0.1, 0.1)], 0.03))
        b.add("frame", _box((L - 0.1, 0.08, 0.06), (0.05, 0, ph - 0.11)), metal)
        for x in (0.05 - L / 2 + 0.1, 0.05 + L / 2 - 0.1):
            b.add("post", _box((0.06, 0.06, ph - 0.14), (x, 0, (ph - 0.14) / 2)), metal)
            b.add("foot", _box((0.08, 0.5, 0.04), (x, 0, 0.02)), metal)
        rack_x = -L / 2 - 0.02
        rack_h = b.u(1.05, 1.2)
        for s in (-1, 1):
            b.add("rack_upright", _box((0.06, 0.06, rack_h), (rack_x, s * 0.5, rack_h / 2)), metal)
            b.add("rack_foot", _box((0.5, 0.07, 0.04), (rack_x, s * 0.5, 0.02)), metal)
        bz = rack_h - 0.08
        b.add("barbell", _rod((rack_x, -bar_len / 2, bz), (rack_x, bar_len / 2, bz), 0.015), (*CHROME, 1.0))
        pr = b.u(0.16, 0.22)
        for s in (-1, 1):
            b.add("plate", _rod((rack_x, s * (bar_len / 2 - 0.25), bz), (rack_x, s * (bar_len / 2 - 0.2), bz), pr, n=20), dark)
    else:  # exercise bike, handlebar at -x
        L, W = b.u(1.0, 1.2), b.u(0.5, 0.6)
        H = b.u(1.1, 1.3)
        for x in (-L / 2 + 0.05, L / 2 - 0.05):
            b.add("stabilizer", _box((0.08, W, 0.06), (x, 0, 0.03)), dark)
        b.add("frame", _rod((L / 2 - 0.05, 0, 0.06), (-L / 2 + 0.25, 0, H - 0.15), 0.035), accent)
        b.add("seat_post", _rod((0.15, 0, 0.3), (0.22, 0, 0.9), 0.025), metal)
        b.add("saddle", _rbox((0.28, 0.2, 0.07), 0.03, (0.23, 0, 0.93)), dark)
        b.add("flywheel", _rod((-L / 2 + 0.25, -0.035, 0.3), (-L / 2 + 0.25, 0.035, 0.3), 0.23, n=24), b.col(METAL, 0.03))
        b.add("handlebar_post", _rod((-L / 2 + 0.25, 0, H - 0.15), (-L / 2 + 0.25, 0, H), 0.02), metal)
        b.add("handlebar", _rod((-L / 2 + 0.25, -0.23, H - 0.03), (-L / 2 + 0.25, 0.23, H - 0.03), 0.015), metal)
        b.add("console", _box((0.06, 0.16, 0.1), (-L / 2 + 0.25, 0, H + 0.03)), dark)
        b.add("pedals", _rod((-0.05, -0.17, 0.35), (-0.05, 0.17, 0.35), 0.015), dark)


def _seating(b: _B, v: int):
    fab = b.pick(FABRICS + BRIGHT[:3], 0.05)
    if v == 0:  # armchair
        W = b.u(0.78, 0.95)
        _upholstered(b, W, b.u(0.8, 0.9), b.u(0.82, 0.98), 1, fab, b.pick(WOODS + [BLACK]), arm_w=b.u(0.13, 0.18))
    elif v == 1:  # bench
        wood = b.pick(WOODS)
        L, D, H = b.u(1.0, 1.5), b.u(0.35, 0.45), b.u(0.43, 0.48)
        if b.u(0, 1) < 0.5:
            b.add("seat", _rbox((D, L, 0.08), 0.025, (0, 0, H - 0.04)), fab)
        else:
            for k in range(3):
                b.add("slat", _box((D / 3 - 0.01, L, 0.04), (-D / 3 + k * D / 3, 0, H - 0.02)), wood)
        _legs4(b, -D / 2 + 0.04, D / 2 - 0.04, -L / 2 + 0.06, L / 2 - 0.06, H - 0.06, 0.045, wood)
        b.add("stretcher", _box((0.03, L - 0.12, 0.04), (0, 0, 0.15)), wood)
    elif v == 2:  # ottoman / pouf
        if b.u(0, 1) < 0.5:
            r, h = b.u(0.25, 0.35), b.u(0.38, 0.45)
            a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            pts = np.concatenate([np.c_[r * cos(a), r * sin(a), np.full(24, z)] * [1 - 0.05 * abs(z - h / 2) / h * 2, 1 - 0.05 * abs(z - h / 2) / h * 2, 1]
                                  for z in (0.0, 0.04, h / 2, h - 0.03)] + [np.array([[0, 0, h]])])
            b.add("pouf", _hull(pts), fab)
        else:
            s, h = b.u(0.5, 0.8), b.u(0.38, 0.45)
            b.add("ottoman", _rbox((s * b.u(0.7, 1.0), s, h - 0.05), 0.04, (0, 0, 0.05 + (h - 0.05) / 2)), fab)
            _legs4(b, -s * 0.3, s * 0.3, -s * 0.4, s * 0.4, 0.05, 0.04, (*BLACK, 1.0), round_legs=True)
    else:  # bean bag
        s = b.u(0.9, 1.1)
        b.shape("bean_bag", _canon_beanbag(), fab, (s, s, b.u(0.9, 1.1)), (0, 0, 0))


def _clothes(b: _B, v: int):
    if v == 0:  # pile of clothes
        s = b.u(0.85, 1.2)
        b.shape("pile", _canon_clothes_pile(), b.pick(FABRICS + BRIGHT, 0.06), (s, s, b.u(0.8, 1.3)), (0, 0, 0))
    elif v == 1:  # clothes rail with hanging garments (rail along y)
        L, H = b.u(1.0, 1.4), b.u(1.5, 1.7)
        metal = (*b.pick([CHROME, BLACK]),)[:3] + (1.0,)
        for s in (-1, 1):
            b.add("upright", _rod((0, s * L / 2, 0.05), (0, s * L / 2, H), 0.013), metal)
            b.add("rack_foot", _box((0.45, 0.04, 0.04), (0, s * L / 2, 0.02)), metal)
        b.add("rail", _rod((0, -L / 2, H), (0, L / 2, H), 0.013), metal)
        n = b.i(4, 7)
        for k in range(n):
            y = -L / 2 + 0.1 + (k + 0.5) * (L - 0.2) / n
            glen = b.u(0.6, 1.0)
            sw = b.u(0.4, 0.46)
            gt = b.u(0.03, 0.05)
            z_top = H - 0.1
            pts = []
            for dy in (-gt / 2, gt / 2):
                pts += [[-0.05, y + dy, z_top + 0.03], [0.05, y + dy, z_top + 0.03], [-sw / 2, y + dy, z_top - 0.04], [sw / 2, y + dy, z_top - 0.04],
                        [-sw / 2 + 0.04, y + dy, z_top - glen], [sw / 2 - 0.04, y + dy, z_top - glen]]
            b.add("garment", _hull(pts), b.pick(FABRICS + BRIGHT, 0.08))
            b.decor("hanger", _rod((0, y, H - 0.06), (0, y, H), 0.004, n=6), metal)
    else:  # stack of folded clothes
        w, d = b.u(0.3, 0.38), b.u(0.25, 0.32)
        z = 0.0
        for k in range(b.i(3, 5)):
            t = b.u(0.035, 0.06)
            b.add("folded", _rbox((d, w, t), 0.012, (b.u(-0.015, 0.015), b.u(-0.015, 0.015), z + t / 2)), b.pick(FABRICS + BRIGHT, 0.08))
            z += t


# clutter ---------------------------------------------------------------------------------


def _box_clutter(b: _B, v: int):
    card = b.col((0.7, 0.55, 0.38), 0.05)
    tape = b.col((0.78, 0.68, 0.5), 0.03)
    z = 0.0
    n = 1 if v == 0 else b.i(2, 3)
    for k in range(n):
        dims = np.array([b.u(0.3, 0.6), b.u(0.3, 0.6), b.u(0.2, 0.45)]) * (1 - 0.15 * k)
        off = (b.u(-0.04, 0.04), b.u(-0.04, 0.04))
        b.add("box", _box(dims, (off[0], off[1], z + dims[2] / 2)), card)
        b.decor("tape", _box((dims[0] + 0.002, 0.05, 0.002), (off[0], off[1], z + dims[2] + 0.001)), tape)
        z += dims[2]


def _lamp(b: _B, v: int):
    metal = b.pick([CHROME, BLACK, (0.7, 0.55, 0.3)], 0.02)
    shade = b.pick([(0.95, 0.92, 0.85), (0.9, 0.88, 0.8), (0.3, 0.3, 0.32)], 0.03)
    if v == 0:  # floor lamp
        H = b.u(1.5, 1.75)
        b.add("base", _cyl(b.u(0.13, 0.17), 0.025, (0, 0, 0.0125), n=20), metal)
        b.add("pole", _cyl(0.012, H - 0.3, (0, 0, (H - 0.3) / 2), n=10), metal)
        r = b.u(0.18, 0.24)
        b.add("shade", _frustum(r, r * 0.7, 0.3, (0, 0, H - 0.3), n=20), shade)
    else:  # tripod floor lamp
        H = b.u(1.4, 1.6)
        wood = b.pick(WOODS)
        for k in range(3):
            a = k * 2 * np.pi / 3
            b.add("leg", _rod((0.3 * cos(a), 0.3 * sin(a), 0), (0, 0, H - 0.35), 0.014, n=8), wood)
        r = b.u(0.22, 0.27)
        b.add("shade", _frustum(r, r * 0.85, 0.32, (0, 0, H - 0.32), n=20), shade)


def _table_lamp(b: _B, v: int):
    shade = b.pick([(0.95, 0.92, 0.85), (0.88, 0.85, 0.78)], 0.03)
    H = b.u(0.4, 0.6)
    if v == 0:
        r = b.u(0.08, 0.11)
        b.add("base", _ell((r, r, H * 0.3), (0, 0, H * 0.3), sub=2), b.pick(POTS + BRIGHT, 0.05))
    else:
        b.add("base", _cyl(0.08, 0.02, (0, 0, 0.01), n=16), (*CHROME, 1.0))
        b.add("stem", _cyl(0.01, H * 0.6, (0, 0, H * 0.3), n=8), (*CHROME, 1.0))
    rs = b.u(0.14, 0.19)
    b.add("shade", _frustum(rs, rs * 0.7, H * 0.4, (0, 0, H * 0.6), n=20), shade)


def _bin(b: _B, v: int):
    c = b.pick([(0.2, 0.2, 0.22), (0.75, 0.75, 0.78), (0.9, 0.9, 0.88), (0.2, 0.4, 0.6)], 0.03)
    if v == 0:  # open round bin (hollow)
        s = b.u(0.85, 1.15)
        b.shape("bin", _canon_bin(), c, (s, s, b.u(0.9, 1.2)), (0, 0, 0))
    else:  # pedal bin with a lid
        w, d, h = b.u(0.25, 0.32), b.u(0.25, 0.3), b.u(0.4, 0.55)
        b.add("body", _rbox((d, w, h - 0.03), 0.04, (0, 0, (h - 0.03) / 2)), c)
        b.add("lid", _rbox((d + 0.01, w + 0.01, 0.03), 0.015, (0, 0, h - 0.015)), (*CHROME, 1.0))
        b.decor("pedal", _box((0.06, 0.1, 0.02), (d / 2 + 0.03, 0, 0.03)), (*BLACK, 1.0))


def _bookshelf(b: _B, v: int):
    wood = b.pick(WOODS + PAINTED)
    if v == 0:
        W, D, H, n = b.u(0.8, 1.0), b.u(0.28, 0.35), b.u(1.7, 2.0), 5
    else:
        W, D, H, n = b.u(0.9, 1.3), b.u(0.28, 0.35), b.u(0.75, 0.9), 2
    t = 0.02
    b.add("back_panel", _box((0.01, W, H), (-D / 2 + 0.005, 0, H / 2)), wood)
    for s in (-1, 1):
        b.add("side", _box((D, t, H), (0, s * (W / 2 - t / 2), H / 2)), wood)
    shelf_z = [0.06 + k * (H - 0.08) / n for k in range(n)] + [H - t / 2]
    b.add("plinth", _box((D, W - 2 * t, 0.06), (0, 0, 0.03)), wood)
    for z in shelf_z[1:]:
        b.add("shelf", _box((D - 0.01, W - 2 * t, t), (0.005, 0, z)), wood)
    for k in range(n):
        z0 = shelf_z[k] + (0.03 if k == 0 else t / 2)
        gap = shelf_z[k + 1] - t / 2 - z0
        y = -W / 2 + t + 0.01
        books = []
        end = W / 2 - t - b.u(0.05, 0.25)
        while y < end - 0.03:
            bw = b.u(0.02, 0.05)
            bh = gap * b.u(0.65, 0.9)
            bd = D * b.u(0.7, 0.85)
            m = _box((bd, bw, bh), (-D / 2 + 0.01 + bd / 2, y + bw / 2, z0 + bh / 2))
            b.decor("book", m, b.pick(BRIGHT + FABRICS, 0.08))
            books.append(m)
            y += bw + 0.002
        if books:
            b.collider(books)


def _vase(b: _B, v: int):
    s = b.u(0.85, 1.15)
    b.shape("vase", _canon_vase(v), b.pick(POTS + BRIGHT, 0.05), (s, s, b.u(0.85, 1.15)), (0, 0, 0))


# --------------------------------------------------------------------------------------
# registry

_Builder = Callable[[_B, int], None]
_CATEGORY_BUILDERS: dict[str, tuple[int, _Builder]] = {
    "chair": (3, _chair),
    "table": (4, _table),
    "picture": (3, _picture),
    "cabinet": (3, _cabinet),
    "cushion": (4, _cushion),
    "sofa": (3, _sofa),
    "bed": (3, _bed),
    "chest_of_drawers": (3, _chest_of_drawers),
    "plant": (4, _plant),
    "sink": (3, _sink),
    "toilet": (3, _toilet),
    "stool": (4, _stool),
    "towel": (3, _towel),
    "tv_monitor": (3, _tv_monitor),
    "shower": (3, _shower),
    "bathtub": (3, _bathtub),
    "counter": (3, _counter),
    "fireplace": (3, _fireplace),
    "gym_equipment": (3, _gym_equipment),
    "seating": (4, _seating),
    "clothes": (3, _clothes),
}
CLUTTER_KINDS: tuple[str, ...] = ("box", "lamp", "table_lamp", "bin", "bookshelf", "vase")
_CLUTTER_BUILDERS: dict[str, tuple[int, _Builder]] = {
    "box": (2, _box_clutter),
    "lamp": (2, _lamp),
    "table_lamp": (2, _table_lamp),
    "bin": (2, _bin),
    "bookshelf": (2, _bookshelf),
    "vase": (2, _vase),
}
assert tuple(_CATEGORY_BUILDERS) == MP3D_CATEGORIES


def asset_kinds() -> tuple[str, ...]:
    """All categories (task-id order) followed by the clutter kinds."""
    return MP3D_CATEGORIES + CLUTTER_KINDS


def _lookup(kind: str) -> tuple[str | None, int, _Builder]:
    if kind in _CATEGORY_BUILDERS:
        n, fn = _CATEGORY_BUILDERS[kind]
        return kind, n, fn
    if kind in _CLUTTER_BUILDERS:
        n, fn = _CLUTTER_BUILDERS[kind]
        return None, n, fn
    raise RimbenchError(f"unknown asset kind {kind!r}; expected one of {', '.join(asset_kinds())}")


def num_variants(kind: str) -> int:
    return _lookup(kind)[1]


def make_asset(category_or_kind: str, variant: int, seed: int = 0,
               params: DecompositionParams = DecompositionParams(),
               build: BuildTarget | None = None) -> Asset:
    """Build one asset. Deterministic in (kind, variant, seed).

    build: the decomposition folder being rebuilt (scenes.rebuild), else the shipped and user
    caches."""
    category, n, fn = _lookup(category_or_kind)
    if isinstance(variant, bool) or not isinstance(variant, (int, np.integer)) or not 0 <= int(variant) < n:
        raise RimbenchError(f"variant {variant!r} out of range for {category_or_kind!r}: expected 0..{n - 1}")
    variant = int(variant)
    b = _B(category_or_kind, variant, int(seed))
    fn(b, variant)
    return _finish(b, category, category_or_kind, variant, params, build)
