"""Geometry with the same bits on every CPU: what house content hashes are made of.

Episode sets record each house's content hash, so a house must build byte for byte the same
on any machine. Three things in numpy and trimesh do not:

- BLAS: `@`, np.dot, np.linalg.norm and trimesh's apply_transform run OpenBLAS kernels
  chosen by CPU (FMA or not, AVX-512 or not), which round differently in the last bit;
- SIMD transcendentals: np.sin, np.cos and np.exp may run CPU-specific vector code;
- convex hulls (qhull) of points that differ in the last bit can triangulate differently,
  so one bit in a vertex becomes a different collision mesh file.

So the house generator builds its meshes here, from IEEE operations that are correctly
rounded (+, -, *, /, sqrt, elementwise) and scalar libm functions (math.cos), never BLAS,
keeping trimesh's own triangulations, and writes STL files whose normals come from the same
operations. What is not checked: a libm other than glibc's (macOS, Windows), or glibc on a
CPU without FMA, may round an occasional sin/cos differently; `rimbench episodes check`
would then report that house's content hash.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import trimesh
from trimesh.remesh import subdivide

from rimbench.errors import RimbenchError


def cos(x):
    """math.cos elementwise (np.cos dispatches to CPU-specific SIMD code)."""
    if np.ndim(x) == 0:
        return math.cos(float(x))
    return np.array([math.cos(float(v)) for v in np.ravel(x)]).reshape(np.shape(x))


def sin(x):
    if np.ndim(x) == 0:
        return math.sin(float(x))
    return np.array([math.sin(float(v)) for v in np.ravel(x)]).reshape(np.shape(x))


def exp(x):
    """math.exp elementwise."""
    return np.array([math.exp(float(v)) for v in np.ravel(x)]).reshape(np.shape(x))


def dot(a, b):
    """Sum over the last axis of a * b, left to right (no BLAS)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out


def norm(v):
    return np.sqrt(dot(v, v))


def affine(points, matrix) -> np.ndarray:
    """points (n, 3) through a 4x4 affine matrix: row i is m[i,0]x + m[i,1]y + m[i,2]z + m[i,3]."""
    p, m = np.asarray(points, float), np.asarray(matrix, float)
    return np.stack([p[:, 0] * m[i, 0] + p[:, 1] * m[i, 1] + p[:, 2] * m[i, 2] + m[i, 3]
                     for i in range(3)], axis=1)


def matmul4(a, b) -> np.ndarray:
    """Product of two 4x4 matrices, summed left to right."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.array([[float(dot(a[i], b[:, j])) for j in range(4)] for i in range(4)])


def transformed(mesh: trimesh.Trimesh, matrix) -> trimesh.Trimesh:
    """The mesh through an affine matrix; a mirroring matrix reverses the faces' winding, as
    trimesh's apply_transform does, so normals still point out."""
    m = np.asarray(matrix, float)
    faces = np.asarray(mesh.faces)
    if _det3(m[:3, :3].tolist()) < 0:
        faces = faces[:, ::-1]
    return trimesh.Trimesh(affine(mesh.vertices, m), faces.copy(), process=False)


def rotation(angle: float, axis, point=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 rotation by `angle` about the line through `point` along `axis` (Rodrigues)."""
    x, y, z = (float(v) for v in axis)
    n = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / n, y / n, z / n
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    r = [[c + x * x * t, x * y * t - z * s, x * z * t + y * s],
         [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
         [z * x * t - y * s, z * y * t + x * s, c + z * z * t]]
    p = [float(v) for v in point]
    m = np.eye(4)
    for i in range(3):
        m[i, :3] = r[i]
        m[i, 3] = p[i] - (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2])
    return m


def _svd_frame(x) -> list[list[float]]:
    """The U of LAPACK's SVD of the column vector x (dgesdd: one Householder reflection,
    signed so that U[:, 0] = x / |x|), its last column flipped to make det(U) = +1."""
    alpha, x1, x2 = (float(v) for v in x)
    xnorm = math.hypot(x1, x2)
    if xnorm == 0.0:
        u, beta = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], alpha
    else:
        beta = -math.copysign(math.hypot(alpha, xnorm), alpha)
        tau, scale = (beta - alpha) / beta, 1.0 / (alpha - beta)
        v = (1.0, x1 * scale, x2 * scale)
        u = [[(1.0 if i == j else 0.0) - tau * v[i] * v[j] for j in range(3)] for i in range(3)]
    for row in u:
        row[0] *= math.copysign(1.0, beta)
    if _det3(u) < 0:
        for row in u:
            row[2] = -row[2]
    return u


def _det3(m) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


_Z_FRAME = _svd_frame((0.0, 0.0, 1.0))


def _z_to(direction) -> np.ndarray:
    """A 4x4 rotation taking +z onto `direction`: the one trimesh's align_vectors gives
    (U_d U_z^T from two SVDs), so rods keep the orientation about their axis they had when
    trimesh built them, computed without LAPACK's CPU-chosen BLAS calls."""
    b, a = _svd_frame(direction), _Z_FRAME
    m = np.eye(4)
    m[:3, :3] = [[sum(b[i][k] * a[j][k] for k in range(3)) for j in range(3)] for i in range(3)]
    return m


def revolve(profile, sections: int, transform=None) -> trimesh.Trimesh:
    """trimesh.creation.revolve of a (radius, z) polyline about the z axis, then the affine
    `transform`: trimesh's faces and vertex layout (slice k, profile point j), with the
    vertices (cos(k 2pi/n) r_j, sin(k 2pi/n) r_j, z_j) recomputed in scalar arithmetic, so
    that parts keep the triangulation they always had (ray casts through edges depend on it)."""
    profile = np.asarray(profile, dtype=float)
    layout = trimesh.creation.revolve(profile, sections=sections, process=False)
    step = (2 * math.pi) / sections           # np.linspace's step, as trimesh spaces the slices
    ring = [(math.cos(k * step), math.sin(k * step)) for k in range(sections)]
    vertices = np.array([(c * r, s * r, z) for c, s in ring for r, z in profile.tolist()])
    if vertices.shape != layout.vertices.shape or not np.allclose(vertices, layout.vertices, atol=1e-9):
        raise RimbenchError(f"trimesh {trimesh.__version__}: revolve lays out its vertices in "
                            f"another order than rimbench.scenes.exact expects")
    faces = np.asarray(layout.faces)
    if transform is not None:
        vertices = affine(vertices, transform)
        if _det3(np.asarray(transform, float)[:3, :3].tolist()) < 0:
            faces = faces[:, ::-1]
    return trimesh.Trimesh(vertices, np.ascontiguousarray(faces))   # merged, as trimesh's are


def cylinder(radius: float, height: float, sections: int, transform=None) -> trimesh.Trimesh:
    """trimesh.creation.cylinder: along z, centred on the origin, then `transform`."""
    half = abs(float(height)) / 2.0
    return revolve([[0, -half], [radius, -half], [radius, half], [0, half]], sections, transform)


def rod(p0, p1, radius: float, sections: int) -> trimesh.Trimesh:
    """trimesh.creation.cylinder(segment=[p0, p1]): a cylinder whose axis runs from p0 to p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    m = _z_to(d)
    m[:3, 3] = p0 + d * 0.5
    return cylinder(radius, float(norm(d)), sections, m)


def icosphere(subdivisions: int) -> trimesh.Trimesh:
    """The unit icosphere: trimesh's icosahedron subdivided, each level pushed onto the sphere
    with elementwise square roots."""
    ico = trimesh.creation.icosahedron()
    v, f = np.asarray(ico.vertices, float), np.asarray(ico.faces)
    v = v / norm(v)[:, None]
    for _ in range(subdivisions):
        v, f = subdivide(v, f)
        v = v / norm(v)[:, None]
    return trimesh.Trimesh(v, f, process=False)


def signed_volume(mesh: trimesh.Trimesh) -> float:
    """Volume by the divergence theorem, summed in a fixed order (sign = winding)."""
    t = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces)]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    return float(math.fsum(dot(a, _cross(b, c))) / 6.0)


def _cross(a, b) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    """Binary STL of the mesh: float32 vertices, each face's unit normal from the same
    vertices by elementwise arithmetic (zero for a degenerate face)."""
    t = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces)]
    n = _cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = norm(n)
    n = np.where(length[:, None] > 0, n / np.where(length > 0, length, 1.0)[:, None], 0.0)
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
    out = np.zeros(len(t), dtype=record)
    out["normal"], out["vertices"] = n, t
    return b"\0" * 80 + struct.pack("<I", len(t)) + out.tobytes()
