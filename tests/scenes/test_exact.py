"""Houses build with the same bytes on every CPU (rimbench.scenes.exact).

The committed episode sets record each house's content hash; a house whose bytes depend on
the CPU's BLAS kernels or SIMD functions is refused on other machines (docs/benchmark.md).
"""

import os
import platform
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import trimesh

from rimbench.scenes import exact
from rimbench.scenes.house import generate_house

SEED = 3   # a small house: two seconds to build

_HASH = f"""
import numpy as np
from rimbench.scenes.house import generate_house
a = np.random.default_rng(0).normal(size=(64, 64))
print(float((a @ a).sum()).hex(), generate_house({SEED}).content_hash)
"""


def _build_with_kernels(coretype: str, tmp_path) -> tuple[str, str]:
    env = dict(os.environ, OPENBLAS_CORETYPE=coretype, RIMBENCH_CACHE=str(tmp_path / coretype))
    out = subprocess.run([sys.executable, "-c", _HASH], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], out[1]


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OpenBLAS x86 kernels")
def test_a_house_is_the_same_under_other_blas_kernels(tmp_path):
    flags = open("/proc/cpuinfo").read() if os.path.exists("/proc/cpuinfo") else ""
    if " fma" not in flags:
        pytest.skip("needs a CPU with FMA for OpenBLAS's Haswell kernels")
    fma_product, fma_house = _build_with_kernels("Haswell", tmp_path)
    sse_product, sse_house = _build_with_kernels("Prescott", tmp_path)
    if fma_product == sse_product:
        pytest.skip("these OpenBLAS kernels round a matrix product alike here: nothing to test")
    assert fma_house == sse_house


def test_a_house_does_not_depend_on_numpys_transcendental_functions(monkeypatch):
    """np.sin and the like run SVML on AVX-512 and other code elsewhere: one ulp more in
    every inexact result must leave the house as it is."""
    reference = generate_house(SEED).content_hash

    def one_ulp_more(function):
        def bumped(*args, **kwargs):
            value = function(*args, **kwargs)
            if np.asarray(value).dtype.kind != "f":
                return value
            return np.where(np.isin(value, (0.0, 1.0, -1.0)), value, np.nextafter(value, np.inf))
        return bumped

    plain = np.cos(0.3)
    for name in ("sin", "cos", "tan", "exp", "log", "arctan2", "arccos", "arcsin", "arctan"):
        monkeypatch.setattr(np, name, one_ulp_more(getattr(np, name)))
    assert np.cos(0.3) != plain
    assert generate_house(SEED).content_hash == reference


@pytest.mark.parametrize("make, expected", [
    (lambda: exact.cylinder(0.3, 0.5, 12), lambda: trimesh.creation.cylinder(radius=0.3, height=0.5, sections=12)),
    (lambda: exact.rod((0.1, 0.2, 0.3), (0.5, -0.2, 0.0), 0.02, 8),
     lambda: trimesh.creation.cylinder(radius=0.02, segment=[(0.1, 0.2, 0.3), (0.5, -0.2, 0.0)], sections=8)),
    (lambda: exact.rod((0, 0, 1), (0, 0, 0), 0.02, 8),       # straight down: the SVD's other branch
     lambda: trimesh.creation.cylinder(radius=0.02, segment=[(0, 0, 1), (0, 0, 0)], sections=8)),
    (lambda: exact.revolve([[0, 0], [0.1, 0], [0.08, 0.3], [0, 0.3]], 20),
     lambda: trimesh.creation.revolve(np.array([[0, 0], [0.1, 0], [0.08, 0.3], [0, 0.3]]), sections=20)),
    (lambda: exact.icosphere(2), lambda: trimesh.creation.icosphere(subdivisions=2)),
])
def test_exact_primitives_are_trimeshs_to_the_last_bits(make, expected):
    """Same faces in the same order and the same vertices up to rounding: houses keep the
    shapes and triangulations they had when trimesh built them."""
    mine, theirs = make(), expected()
    np.testing.assert_array_equal(mine.faces, theirs.faces)
    np.testing.assert_allclose(mine.vertices, theirs.vertices, rtol=0, atol=1e-14)


def test_affine_transforms_match_numpy_and_mirrors_keep_faces_outward():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3))
    m = exact.rotation(0.7, (1.0, 2.0, -0.5), (0.3, 0.0, 1.0))
    np.testing.assert_allclose(exact.affine(points, m), points @ m[:3, :3].T + m[:3, 3], atol=1e-14)
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-15)
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    mirrored = exact.transformed(box, np.diag([-1.0, 1.0, 1.0, 1.0]))
    assert exact.signed_volume(mirrored) == pytest.approx(6.0)
    assert exact.signed_volume(trimesh.Trimesh(mirrored.vertices, box.faces, process=False)) == pytest.approx(-6.0)


def test_stl_bytes_load_in_mujoco_with_the_vertices_and_outward_normals(tmp_path):
    box = trimesh.creation.box(extents=(0.2, 0.4, 0.6))
    data = exact.stl_bytes(box)
    assert len(data) == 84 + 50 * len(box.faces)
    record = np.frombuffer(data[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    np.testing.assert_allclose(record["n"], box.face_normals, atol=1e-7)
    xml = '<mujoco><asset><mesh name="m" file="m.stl"/></asset><worldbody><geom type="mesh" mesh="m"/></worldbody></mujoco>'
    model = mujoco.MjModel.from_xml_string(xml, {"m.stl": data})
    np.testing.assert_allclose(model.geom_aabb[0, 3:], (0.1, 0.2, 0.3), atol=1e-6)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    degenerate = np.frombuffer(exact.stl_bytes(flat)[84:], dtype=record.dtype)
    assert (degenerate["n"] == 0).all()
