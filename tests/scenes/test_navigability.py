"""Navigability: rasterisation, inflation, components, geodesic distances, paths, maps.

Every layout is a small hand-made MJCF string; analytic answers are computed here.
"""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from rimbench.errors import RimbenchError
from rimbench.scenes import navigability as nv
from rimbench.scenes.navigability import (
    GeodesicField,
    OccupancyGrid,
    geodesic_distance,
    navigation_mesh,
    occupancy_from_model,
    path_length,
)

from rimbench.sim.views import draw_topdown

BAND = (0.05, 1.1)

# the 2% / 3 cm accuracy targets are met by fast marching (scikit-fmm); the Dijkstra
# fallback used without it is held to 3% in test_dijkstra_fallback_accuracy
needs_fmm = pytest.mark.skipif(nv.skfmm is None, reason="scikit-fmm is not installed")
WALL_T = 0.12
WALL_H = 2.0


# --------------------------------------------------------------------------------------
# MJCF helpers
# --------------------------------------------------------------------------------------


def wall(x0: float, y0: float, x1: float, y1: float, name: str = "", h: float = WALL_H) -> str:
    """An axis-aligned box covering [x0, x1] x [y0, y1] from the floor to h."""
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    nm = f' name="{name}"' if name else ""
    return (
        f'<geom{nm} type="box" pos="{cx} {cy} {h / 2}" '
        f'size="{(x1 - x0) / 2} {(y1 - y0) / 2} {h / 2}"/>'
    )


def build(world: str, assets: str = "") -> mujoco.MjModel:
    xml = f"""
    <mujoco>
      <asset>{assets}</asset>
      <worldbody>
        <geom name="floor" type="plane" size="30 30 0.1"/>
        {world}
      </worldbody>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def corridor_model() -> mujoco.MjModel:
    # two walls 10 m long whose inner faces are 1.2 m apart (y = 0 and y = 1.2)
    return build(wall(0, -WALL_T, 10, 0) + wall(0, 1.2, 10, 1.2 + WALL_T))


def l_room_model() -> mujoco.MjModel:
    # the L = [0, 8] x [0, 2]  U  [0, 2] x [0, 8]; the inner corner is at (2, 2)
    t = WALL_T
    return build(
        wall(-t, -t, 8 + t, 0)  # bottom
        + wall(-t, -t, 0, 8 + t)  # left
        + wall(8, 0, 8 + t, 2)  # end of the x arm
        + wall(0, 8, 2, 8 + t)  # end of the y arm
        + wall(2, 2, 8 + t, 8 + t)  # the missing quadrant, solid
    )


DOOR_HALF = 0.45  # a 0.9 m door


def two_rooms_model(door_half: float = DOOR_HALF) -> mujoco.MjModel:
    # rooms [-4, 0] x [-3, 3] and [0, 4] x [-3, 3]; dividing wall x in [-0.06, 0.06]
    t, h = WALL_T, WALL_T / 2
    return build(
        wall(-4 - t, -3 - t, 4 + t, -3)
        + wall(-4 - t, 3, 4 + t, 3 + t)
        + wall(-4 - t, -3, -4, 3)
        + wall(4, -3, 4 + t, 3)
        + wall(-h, -3, h, -door_half)
        + wall(-h, door_half, h, 3)
    )


# --------------------------------------------------------------------------------------
# analytic helpers
# --------------------------------------------------------------------------------------


def minkowski_cells(boundary_xy: np.ndarray, h: float) -> float:
    """Expected conservative cell count: area(conv(shape) (+) cell square) / h^2."""
    sq = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) / 2
    pts = (boundary_xy[:, None, :] + sq[None]).reshape(-1, 2)
    return ConvexHull(pts).volume / h**2


def circle(c, R, n=2000):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[c[0] + R * np.cos(a), c[1] + R * np.sin(a)]


def sample_polyline(pts: np.ndarray, step: float) -> np.ndarray:
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(math.ceil(np.linalg.norm(b - a) / step)), 1)
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.vstack([np.atleast_2d(o) for o in out])


# --------------------------------------------------------------------------------------
# grid basics
# --------------------------------------------------------------------------------------


def test_cell_world_round_trip():
    g = OccupancyGrid((-1.0, 2.0), 0.05, np.zeros((40, 60), bool))
    xy = np.array([[-0.99, 2.01], [1.234, 3.91]])
    r, c = g.world_to_cell(xy)
    assert r.tolist() == [0, 38] and c.tolist() == [0, 44]
    ctr = g.cell_to_world((r, c))
    assert np.all(np.abs(ctr - xy) <= 0.025 + 1e-12)
    assert np.allclose(g.cell_to_world(np.array([0, 0])), [-0.975, 2.025])
    assert np.allclose(g.cell_to_world(np.stack([r, c], -1)), ctr)


def test_inflate_disc():
    occ = np.zeros((101, 101), bool)
    occ[50, 50] = True
    g = OccupancyGrid((0.0, 0.0), 0.05, occ)
    inf = g.inflate(0.5).occupied
    # a disc of radius 0.5 + half a cell around the cell's centre
    assert abs(inf.sum() * 0.05**2 - math.pi * 0.525**2) / (math.pi * 0.525**2) < 0.03
    assert g.inflate(0.0).occupied.sum() == 1
    with pytest.raises(RimbenchError):
        g.inflate(-1.0)


# --------------------------------------------------------------------------------------
# corridor
# --------------------------------------------------------------------------------------


@needs_fmm
@pytest.mark.parametrize("res", [0.05, 0.025])
def test_corridor_inflation_width_and_straight_geodesic(res):
    grid = occupancy_from_model(corridor_model(), BAND, resolution=res)
    r = 0.27
    nav = navigation_mesh(grid, r)
    # the raw grid: walls occupy exactly their cells (faces on cell boundaries)
    ys = grid.cell_to_world((np.arange(grid.shape[0]), np.zeros(grid.shape[0], int)))[:, 1]
    row_in = (ys > 0) & (ys < 1.2)
    _, col = grid.world_to_cell(np.array([5.0, 0.6]))
    assert not grid.occupied[row_in, col].any()
    assert row_in.sum() == round(1.2 / res)
    # 1.2 - 2 * 0.27 = 0.66 m of free strip: the cell centres inside it
    free = nav.navigable[row_in, col]
    assert free.sum() in (math.floor(0.66 / res), math.ceil(0.66 / res))
    fy = ys[row_in][free]
    assert fy.min() >= r - 1e-9 and fy.max() <= 1.2 - r + 1e-9
    # geodesic between the ends equals the Euclidean distance
    a, b = np.array([0.4, 0.6]), np.array([9.6, 0.6])
    d = geodesic_distance(nav, a, b)
    assert abs(d - 9.2) < 0.03, d
    # off-axis inside the strip: still a straight line
    a2, b2 = np.array([0.4, 0.35]), np.array([9.6, 0.85])
    d2 = geodesic_distance(nav, a2, b2)
    assert abs(d2 - np.linalg.norm(b2 - a2)) < 0.03, d2


@needs_fmm
def test_corridor_distance_at_subcell():
    nav = navigation_mesh(occupancy_from_model(corridor_model(), BAND), 0.27)
    target = np.array([9.5, 0.6])
    f = GeodesicField(nav, target)
    rng = np.random.default_rng(1)
    q = np.c_[rng.uniform(0.5, 9.0, 200), rng.uniform(0.45, 0.75, 200)]
    err = np.abs(f.distance_at(q) - np.linalg.norm(q - target, axis=1))
    assert err.max() < 0.015, err.max()
    # right at the target: exact
    assert f.distance_at(target) == pytest.approx(0.0, abs=1e-9)
    assert f.distance_at(target + [0.03, 0.01]) == pytest.approx(math.hypot(0.03, 0.01), abs=1e-9)


# --------------------------------------------------------------------------------------
# L-shaped room
# --------------------------------------------------------------------------------------


def l_room_analytic(P, Q, C, r):
    """Tangent - arc - tangent around the corner C rounded by inflation radius r.

    The path wraps the arc on the free side (toward (-1, -1) from C)."""
    d1, d2 = math.dist(P, C), math.dist(Q, C)
    a1 = math.atan2(P[1] - C[1], P[0] - C[0])
    a2 = math.atan2(Q[1] - C[1], Q[0] - C[0])
    wrap = 2 * math.pi - (a2 - a1)  # the way round that does not cross the solid quadrant
    arc = wrap - math.acos(r / d1) - math.acos(r / d2)
    assert arc > 0
    return math.sqrt(d1**2 - r**2) + math.sqrt(d2**2 - r**2) + r * arc


@needs_fmm
@pytest.mark.parametrize("res", [0.05, 0.025])
def test_l_room_geodesic_around_inflated_corner(res):
    nav = navigation_mesh(occupancy_from_model(l_room_model(), BAND, resolution=res), 0.27)
    P, Q, C = (7.0, 1.0), (1.0, 7.0), (2.0, 2.0)
    expect = l_room_analytic(P, Q, C, 0.27)  # 10.530 m (via the bare corner 10.198 m)
    d = geodesic_distance(nav, P, Q)
    assert abs(d - expect) / expect < 0.02, (d, expect)
    # a less symmetric pair
    P2, Q2 = (6.3, 0.6), (1.5, 5.2)
    e2 = l_room_analytic(P2, Q2, C, 0.27)
    d2 = geodesic_distance(nav, P2, Q2)
    assert abs(d2 - e2) / e2 < 0.02, (d2, e2)


@needs_fmm
def test_l_room_shortest_path():
    nav = navigation_mesh(occupancy_from_model(l_room_model(), BAND), 0.27)
    P, Q = np.array([7.0, 1.0]), np.array([1.0, 7.0])
    f = GeodesicField(nav, Q)
    path = f.shortest_path(P)
    assert np.allclose(path[0], P) and np.allclose(path[-1], Q)
    dense = sample_polyline(path, 0.005)
    assert np.all(nav.is_navigable(dense))
    L = path_length(path)
    d = f.distance_at(P)
    assert abs(L - d) / d < 0.02, (L, d)
    expect = l_room_analytic(P, Q, (2.0, 2.0), 0.27)
    assert abs(L - expect) / expect < 0.015, (L, expect)
    assert len(path) <= 8  # string pulled: a handful of vertices around the corner


# --------------------------------------------------------------------------------------
# two rooms through a door
# --------------------------------------------------------------------------------------


def door_analytic(P, Q, r, half_t=WALL_T / 2, door_half=DOOR_HALF):
    """P, Q below the door's lower jamb level on either side: tangent - arc - flat - arc
    - tangent around the inflated end of the lower wall (corners (+-half_t, -door_half))."""
    total = 2 * half_t  # the flat part along the inflated wall end
    for X, cx in ((P, -half_t), (Q, half_t)):
        C = (cx, -door_half)
        d = math.dist(X, C)
        ang = math.atan2(X[1] - C[1], X[0] - C[0])
        # angle between the ray to X and the top of the circle (pi/2), the long way round
        # the free side (away from the wall below)
        if cx < 0:
            tang = ang - math.acos(r / d) + 2 * math.pi  # upper-left tangent point
            arc = tang - math.pi / 2
        else:
            tang = ang + math.acos(r / d)  # upper-right tangent point
            arc = math.pi / 2 - tang
        assert arc > 0
        total += math.sqrt(d * d - r * r) + r * arc
    return total


@needs_fmm
@pytest.mark.parametrize("res", [0.05, 0.025])
def test_door_passes_small_robot_blocks_large(res):
    grid = occupancy_from_model(two_rooms_model(), BAND, resolution=res)
    small, large = navigation_mesh(grid, 0.27), navigation_mesh(grid, 0.5)
    assert small.is_navigable((0.0, 0.0)) and not large.is_navigable((0.0, 0.0))
    P, Q = np.array([-3.0, -2.0]), np.array([3.0, -2.0])
    assert large.is_navigable(P) and large.is_navigable(Q)
    assert geodesic_distance(large, P, Q) == math.inf
    f_large = GeodesicField(large, Q)
    assert np.isinf(f_large.distance[large.grid.world_to_cell(P)])
    with pytest.raises(RimbenchError):
        f_large.shortest_path(P)
    # the small robot goes through the door
    expect = door_analytic(P, Q, 0.27)  # 7.05 m; Euclidean is 6
    d = geodesic_distance(small, P, Q)
    assert abs(d - expect) / expect < 0.02, (d, expect)
    # components: one for the small robot, two rooms for the large one
    assert small.component(P).is_navigable(Q)
    assert not large.component(P).is_navigable(Q)


@needs_fmm
def test_door_shortest_path_and_straight_case():
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    P, Q = np.array([-3.0, -2.0]), np.array([3.0, -2.0])
    f = GeodesicField(nav, Q)
    path = f.shortest_path(P)
    assert np.allclose(path[0], P) and np.allclose(path[-1], Q)
    dense = sample_polyline(path, 0.005)
    assert np.all(nav.is_navigable(dense))
    near_wall = np.abs(dense[:, 0]) < 0.06
    assert near_wall.any() and np.all(np.abs(dense[near_wall, 1]) < DOOR_HALF)
    L, d = path_length(path), f.distance_at(P)
    assert abs(L - d) / d < 0.02, (L, d)
    expect = door_analytic(P, Q, 0.27)
    assert abs(L - expect) / expect < 0.015, (L, expect)
    # a pair whose straight line clears the door: geodesic = Euclidean
    A, B = np.array([-3.0, -2.0]), np.array([3.0, 2.0])
    assert geodesic_distance(nav, A, B) == pytest.approx(np.linalg.norm(B - A), abs=0.03)


@needs_fmm
def test_multiple_targets_nearest_wins():
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    P = np.array([-3.0, -2.0])
    far, near = np.array([3.0, -2.0]), np.array([-1.0, 1.0])
    f = GeodesicField(nav, np.stack([far, near]))
    assert f.distance_at(P) == pytest.approx(np.linalg.norm(near - P), abs=0.03)
    path = f.shortest_path(P)
    assert np.allclose(path[-1], near)


def test_dijkstra_fallback_accuracy():
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    P, Q = np.array([-3.0, -2.0]), np.array([3.0, -2.0])
    expect = door_analytic(P, Q, 0.27)
    d = GeodesicField(nav, Q, method="dijkstra").distance_at(P)
    assert abs(d - expect) / expect < 0.03, (d, expect)
    nav_c = navigation_mesh(occupancy_from_model(corridor_model(), BAND), 0.27)
    d = GeodesicField(nav_c, (9.6, 0.6), method="dijkstra").distance_at((0.4, 0.6))
    assert abs(d - 9.2) < 0.03


@needs_fmm
def test_free_space_accuracy_all_directions():
    nav = navigation_mesh(OccupancyGrid((0.0, 0.0), 0.05, np.zeros((300, 300), bool)), 0.0)
    t = np.array([7.513, 7.521])
    f = GeodesicField(nav, t)
    q = np.random.default_rng(3).uniform(0.3, 14.7, (3000, 2))
    E = np.linalg.norm(q - t, axis=1)
    err = np.abs(f.distance_at(q) - E)
    assert err.max() < 0.015
    assert (err / E)[E > 1.0].max() < 0.01


def test_no_corner_cutting():
    # a staircase of cells touching only at corners: closed for a point robot
    occ = np.zeros((40, 40), bool)
    for k in range(40):
        occ[k, k] = True
    nav = navigation_mesh(OccupancyGrid((0.0, 0.0), 0.05, occ), 0.0)
    f = GeodesicField(nav, (1.5, 0.5))  # below the diagonal
    assert np.isfinite(f.distance_at((1.0, 0.2)))
    assert np.isinf(f.distance_at((0.5, 1.5)))  # above it


def test_distance_at_in_inflated_cell_and_outside():
    nav = navigation_mesh(occupancy_from_model(corridor_model(), BAND), 0.27)
    f = GeodesicField(nav, (9.5, 0.6))
    # 0.15 m from the wall: inside the inflation margin, reads the nearest reachable cell
    d = f.distance_at((5.0, 0.15))
    assert math.hypot(4.5, 0.45) <= d < math.hypot(4.5, 0.45) + 0.25
    # (the corridor is open at both ends, so outside its walls is reachable)
    assert np.isfinite(f.distance_at((5.0, -0.4)))
    # outside a closed house, in the inflation margin of its outer wall: unreachable
    nav2 = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    f2 = GeodesicField(nav2, (-2.0, 0.0))
    assert not nav2.is_navigable((0.0, -3.37))
    assert f2.distance_at((0.0, -3.37)) == math.inf
    assert not nav2.is_navigable((-2.0, -2.9))
    assert f2.distance_at((-2.0, -2.9)) == pytest.approx(2.9, abs=0.03)


# --------------------------------------------------------------------------------------
# rasterisation of single geoms
# --------------------------------------------------------------------------------------

PYRAMID = '<mesh name="pyr" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0  0 0 1  0.1 0 0.3  0 -0.1 0.2"/>'


def shapes_model() -> mujoco.MjModel:
    c30, s30 = math.cos(math.radians(15)), math.sin(math.radians(15))  # half angle quat
    return build(
        f"""
        <geom name="rotbox" type="box" pos="0.011 0.017 0.5" size="0.8 0.4 0.5" quat="{c30} 0 0 {s30}"/>
        <geom name="cyl" type="cylinder" pos="3.013 0.006 0.4" size="0.4 0.4"/>
        <geom name="pyr" type="mesh" mesh="pyr" pos="6.012 0.009 0"/>
        <geom name="ball" type="sphere" pos="0.014 3.008 1.3" size="0.5"/>
        <geom name="caps" type="capsule" pos="3.009 3.011 0.3" size="0.15 0.5" euler="0 90 0"/>
        <geom name="ell" type="ellipsoid" pos="6.007 3.016 0.5" size="0.5 0.3 0.2" euler="0 0 20"/>
        <geom name="shelf" type="box" pos="0 6 1.5" size="0.5 0.3 0.02"/>
        <geom name="table" type="box" pos="3.012 6.013 0.55" size="0.5 0.3 0.6"/>
        <geom name="ghost" type="box" pos="6 6 0.5" size="0.3 0.3 0.3" contype="0" conaffinity="0"/>
        <body name="crate" pos="0 9 0.3"><freejoint/><geom type="box" size="0.3 0.3 0.3"/></body>
        <body name="arm" pos="3 9 0"><joint type="hinge" axis="0 0 1"/>
          <body name="arm_child" pos="0 0 0.3"><geom name="child" type="box" size="0.3 0.3 0.3"/></body>
        </body>
        <body name="fixed" pos="6 9 0.3"><geom name="welded" type="box" size="0.3 0.3 0.3"/></body>
        """,
        assets=PYRAMID,
    )


def geom_cells(model, name, res):
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    grid = occupancy_from_model(model, BAND, resolution=res, bounds=(-2, -2, 8, 11), include=lambda g: g == gid)
    return int(grid.occupied.sum())


def rect(c, w, h, ang):
    x = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    return c + x @ R.T


@pytest.mark.parametrize("res", [0.05, 0.025])
def test_footprints(res):
    m = shapes_model()
    h = res
    ell = np.c_[0.5 * np.cos(np.linspace(0, 2 * np.pi, 2000)), 0.3 * np.sin(np.linspace(0, 2 * np.pi, 2000))]
    a20 = math.radians(20)
    ell = ell @ np.array([[math.cos(a20), math.sin(a20)], [-math.sin(a20), math.cos(a20)]])
    r_ball = math.sqrt(0.5**2 - 0.2**2)  # the sphere cut at the band's top (1.1)
    stadium = np.vstack([circle((-0.5, 0), 0.15), circle((0.5, 0), 0.15)])
    # positions are off the cell lattice on purpose: the Minkowski estimate is the expected
    # count for a footprint placed at random; edges that fall exactly on cell boundaries
    # add no cells (tested with the walls above)
    cases = {
        # name: (exact footprint area, boundary points of the footprint)
        "rotbox": (1.6 * 0.8, rect(np.zeros(2), 1.6, 0.8, math.radians(30))),
        "cyl": (math.pi * 0.16, circle((0, 0), 0.4)),
        "pyr": (0.95**2, rect(np.zeros(2), 0.95, 0.95, 0.0)),  # cut at z = 0.05
        "ball": (math.pi * r_ball**2, circle((0, 0), r_ball)),
        "caps": (0.3 * 1.0 + math.pi * 0.15**2, stadium),
        "ell": (math.pi * 0.5 * 0.3, ell),
        "table": (1.0 * 0.6, rect(np.zeros(2), 1.0, 0.6, 0.0)),
    }
    for name, (area, boundary) in cases.items():
        n = geom_cells(m, name, res)
        expect = minkowski_cells(boundary, h)
        assert n * h * h >= area, name  # conservative: covers the footprint
        assert abs(n - expect) / expect < 0.03, (name, n, expect)
    # above the band, not colliding, dynamic: ignored; welded to the world: included
    for name in ("shelf", "ghost", "child"):
        assert geom_cells(m, name, res) == 0, name
    assert geom_cells(m, "welded", res) > 0
    grid = occupancy_from_model(m, BAND, resolution=res)
    nav = navigation_mesh(grid, 0.0)
    assert nav.is_navigable((0.0, 9.0))  # the free-jointed crate is not an obstacle
    assert not nav.is_navigable((6.0, 9.0))
    assert nav.is_navigable((0.0, 6.0))  # under the shelf


def test_band_selects_geoms():
    m = shapes_model()
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "shelf")
    grid = occupancy_from_model(m, (0.05, 1.6), include=lambda g: g == gid, bounds=(-2, -2, 8, 11))
    assert grid.occupied.sum() > 0
    with pytest.raises(RimbenchError):
        occupancy_from_model(m, (1.0, 0.5))


@pytest.mark.parametrize("res", [0.05, 0.025])
@pytest.mark.parametrize("angle", [0, 7, 22.5, 30, 45, 61, 83])
def test_thin_wall_never_leaks(res, angle):
    # a closed 4 x 4 room split by a 0.12 m wall through its centre, at an angle
    t = WALL_T
    a = math.radians(angle)
    qw, qz = math.cos(a / 2), math.sin(a / 2)
    m = build(
        wall(-2 - t, -2 - t, 2 + t, -2)
        + wall(-2 - t, 2, 2 + t, 2 + t)
        + wall(-2 - t, -2, -2, 2)
        + wall(2, -2, 2 + t, 2)
        + f'<geom type="box" pos="0 0 1" size="3 {t / 2} 1" quat="{qw} 0 0 {qz}"/>'
    )
    nav = navigation_mesh(occupancy_from_model(m, BAND, resolution=res), 0.0)
    n = np.array([-math.sin(a), math.cos(a)])  # wall normal
    side_a, side_b = 1.0 * n, -1.0 * n
    comp = nav.component(side_a)
    assert comp.is_navigable(side_a) and not comp.is_navigable(side_b)
    assert geodesic_distance(nav, side_a, side_b) == math.inf


# --------------------------------------------------------------------------------------
# navigation mesh utilities
# --------------------------------------------------------------------------------------


def test_snap_sample_component():
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.5)
    rng = np.random.default_rng(0)
    pts = nav.sample(rng, 500)
    assert pts.shape == (500, 2) and np.all(nav.is_navigable(pts))
    room_a = nav.component((-2.0, 0.0))
    pa = room_a.sample(rng, 200)
    assert np.all(pa[:, 0] < 0)
    # snapping a point inside the wall lands on a navigable cell centre nearby
    s = nav.snap((0.0, -1.0))
    assert nav.is_navigable(s) and np.linalg.norm(s - [0.0, -1.0]) < 0.7
    s2 = nav.snap(np.array([[0.0, -1.0], [-2.0, 0.0]]))
    assert s2.shape == (2, 2) and np.allclose(s2[1], [-2.0, 0.0], atol=0.036)
    assert nav.is_navigable(np.array([[-2.0, 0.0], [0.0, 0.0], [100.0, 0.0]])).tolist() == [True, False, False]


def test_non_navigable_target_is_snapped_and_path_ends_there():
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    obj = np.array([3.9, 0.0])  # an object against the wall: not a robot position
    f = GeodesicField(nav, obj)
    assert nav.is_navigable(f.targets[0])
    path = f.shortest_path((-3.0, 0.0))
    assert np.allclose(path[-1], f.targets[0])
    assert np.isfinite(f.distance_at((-3.0, 0.0)))


# --------------------------------------------------------------------------------------
# speed, drawing
# --------------------------------------------------------------------------------------


def random_house_grid(n=600, res=0.05, seed=0) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    occ = np.zeros((n, n), bool)
    occ[:3], occ[-3:], occ[:, :3], occ[:, -3:] = True, True, True, True
    for k in range(60, n - 10, 100):  # room walls with doors
        occ[k : k + 3, :] = True
        occ[:, k : k + 3] = True
        for j in range(30, n, 100):
            occ[k : k + 3, j : j + 20] = False
            occ[j : j + 20, k : k + 3] = False
    for _ in range(150):  # furniture
        r, c = rng.integers(5, n - 30, 2)
        occ[r : r + rng.integers(5, 25), c : c + rng.integers(5, 25)] = True
    return OccupancyGrid((0.0, 0.0), res, occ)


def test_a_600x600_field_reaches_the_component_and_its_path_is_navigable():
    """A house-sized grid (its speed: benchmarks/planner_speed.py; no wall-clock asserts in
    tests, the machines are shared)."""
    nav = navigation_mesh(random_house_grid(), 0.27).largest_component()
    rng = np.random.default_rng(0)
    f = GeodesicField(nav, nav.sample(rng, 5))
    assert np.isfinite(f.distance[nav.navigable]).mean() > 0.99
    start = nav.sample(rng, 1)[0]
    path = f.shortest_path(start)
    assert np.all(nav.is_navigable(sample_polyline(path, 0.01)))
    d = f.distance_at(start)
    assert abs(path_length(path) - d) <= 0.02 * d + 0.03


def test_draw_topdown(tmp_path):
    nav = navigation_mesh(occupancy_from_model(two_rooms_model(), BAND), 0.27)
    f = GeodesicField(nav, (3.0, -2.0))
    path = f.shortest_path((-3.0, -2.0))
    out = tmp_path / "map.png"
    img = draw_topdown(
        nav,
        str(out),
        rooms=[
            (np.array([[-4, -3], [0, -3], [0, 3], [-4, 3]]), "kitchen", (250, 180, 60)),
            (np.array([[0, -3], [4, -3], [4, 3], [0, 3]]), "bedroom", (90, 160, 250)),
        ],
        objects=[((3.2, 2.5), "bed"), ((-3.5, 2.5), "chair")],
        trajectories=[{"points": path, "color": (220, 30, 30)}],
        px_per_cell=3,
    )
    ny, nx = nav.grid.shape
    assert img.dtype == np.uint8 and img.shape == (ny * 3, nx * 3, 3)
    back = cv2.imread(str(out))
    assert back.shape == img.shape
    assert np.array_equal(back[..., ::-1], img)
    # +y is up: the top wall (y = 3) is near the top of the image
    r_top, _ = nav.grid.world_to_cell(np.array([0.0, 3.05]))
    assert (ny - 1 - r_top) * 3 < img.shape[0] // 4
