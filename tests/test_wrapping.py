"""Tests of cdpr_sim.wrapping: cable wrapping on a finite cylinder (docs/design.md §5)."""

from __future__ import annotations

import math
import pathlib
import sys

_SRC = pathlib.Path(__file__).resolve().parents[1] / "ros2_ws/src/cdpr_sim"
if _SRC.is_dir() and str(_SRC) not in sys.path:  # source tree; an installed package also works
    sys.path.insert(0, str(_SRC))

import numpy as np
import pytest
from scipy.optimize import minimize

from cdpr_sim.wrapping import (
    CableGeometry,
    Cylinder,
    WrapMemory,
    advance_wrap,
    anchor_unit,
    cable_geometry,
    obstacle_force,
    update_memory,
    wrapped_path,
)

Z = np.array([0.0, 0.0, 1.0])
ORIGIN = np.zeros(3)


# --------------------------------------------------------------------------- independent helpers
def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right-handed (f1, f2) with f1 x f2 = axis, built differently from the module's basis."""
    seed = np.array([0.3, -0.7, 0.65])
    f1 = seed - (seed @ axis) * axis
    if np.linalg.norm(f1) < 1e-3:
        seed = np.array([0.9, 0.2, -0.4])
        f1 = seed - (seed @ axis) * axis
    f1 /= np.linalg.norm(f1)
    return f1, np.cross(axis, f1)


def _surface_point(cyl: Cylinder, phi: float, h: float, f1: np.ndarray, f2: np.ndarray):
    return cyl.center + cyl.radius * (math.cos(phi) * f1 + math.sin(phi) * f2) + h * cyl.axis


def _angle_height(cyl: Cylinder, p: np.ndarray, f1: np.ndarray, f2: np.ndarray):
    q = p - cyl.center
    return math.atan2(q @ f2, q @ f1), float(q @ cyl.axis)


def _radial_normal(cyl: Cylinder, p: np.ndarray) -> np.ndarray:
    q = p - cyl.center
    q = q - (q @ cyl.axis) * cyl.axis
    return q / np.linalg.norm(q)


def _numerical_length(
    a: np.ndarray, b: np.ndarray, cyl: Cylinder, side: int, c0: np.ndarray, d0: np.ndarray, arc0: float, rng
) -> float:
    """Minimise |A-C| + sqrt((r dphi)^2 + (hD-hC)^2) + |D-B| near (but not at) the closed form."""
    f1, f2 = _basis(cyl.axis)
    phi_c, h_c = _angle_height(cyl, c0, f1, f2)
    phi_d, h_d = _angle_height(cyl, d0, f1, f2)
    # Pick the 2 pi representative of phi_d that matches the closed-form arc.
    phi_d += 2.0 * math.pi * round((phi_c + side * arc0 - phi_d) / (2.0 * math.pi))
    r = cyl.radius

    def total(x: np.ndarray) -> float:
        c = _surface_point(cyl, x[0], x[1], f1, f2)
        d = _surface_point(cyl, x[2], x[3], f1, f2)
        dphi = side * (x[2] - x[0])
        return np.linalg.norm(a - c) + math.hypot(r * dphi, x[3] - x[1]) + np.linalg.norm(d - b)

    def clearance(x: np.ndarray) -> np.ndarray:
        # Free segments must not enter the cylinder: A (resp. B) on the outer side of the
        # tangent plane at C (resp. D). Without this the tangent solution is only an inflection.
        n_c = math.cos(x[0]) * f1 + math.sin(x[0]) * f2
        n_d = math.cos(x[2]) * f1 + math.sin(x[2]) * f2
        return np.array([(a - cyl.center) @ n_c - r, (b - cyl.center) @ n_d - r])

    x0 = np.array([phi_c, h_c, phi_d, h_d])
    x0 = x0 + np.array([0.05, 0.01, -0.05, -0.01]) * rng.uniform(0.5, 1.0, 4) * [-side, 1, side, 1]
    best = minimize(
        total,
        x0,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": clearance}],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    assert best.success, best.message
    assert np.all(clearance(best.x) > -1e-9)
    return float(best.fun)


def _random_wrapped_config(rng):
    """Random cylinder and one cable whose straight segment cuts the body near its middle."""
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    cyl = Cylinder(center=rng.uniform(-0.5, 0.5, 3), axis=axis, radius=rng.uniform(0.03, 0.08), length=3.0)
    while True:
        w = rng.standard_normal(3)
        w /= np.linalg.norm(w)
        if abs(w @ cyl.axis) < 0.6:
            break
    f1, f2 = _basis(cyl.axis)
    off = rng.uniform(0.1, 0.8) * cyl.radius
    ang = rng.uniform(0, 2 * math.pi)
    p = cyl.center + rng.uniform(-0.2, 0.2) * cyl.axis + off * (math.cos(ang) * f1 + math.sin(ang) * f2)
    a = p - rng.uniform(1.0, 3.0) * w
    b = p + rng.uniform(0.3, 1.5) * w
    return cyl, a, b


def _helix_tangent(cyl: Cylinder, p: np.ndarray, side: int, dphi: float, dh: float):
    """Unit direction of travel C -> D of the helix at surface point p."""
    t_phi = np.cross(cyl.axis, _radial_normal(cyl, p))  # counter-clockwise tangent
    v = side * cyl.radius * dphi * t_phi + dh * cyl.axis
    return v / np.linalg.norm(v)


def _check_wrapped_cable(geo: CableGeometry, i: int, a, b, cyl: Cylinder, side: int):
    """Tangency (2), contact points on the surface, helix-tangent continuation."""
    c, d = geo.point_c[i], geo.point_d[i]
    for p in (c, d):
        q = p - cyl.center
        radial = q - (q @ cyl.axis) * cyl.axis
        assert abs(np.linalg.norm(radial) - cyl.radius) < 1e-9
    n_c, n_d = _radial_normal(cyl, c), _radial_normal(cyl, d)
    assert abs(((c - a) / np.linalg.norm(c - a)) @ n_c) < 1e-9
    assert abs(((d - b) / np.linalg.norm(d - b)) @ n_d) < 1e-9
    np.testing.assert_allclose(geo.unit_at_exit[i], (c - a) / np.linalg.norm(c - a), atol=1e-12)
    np.testing.assert_allclose(geo.unit_at_anchor[i], (d - b) / np.linalg.norm(d - b), atol=1e-12)
    dh = (d - c) @ cyl.axis
    np.testing.assert_allclose(_helix_tangent(cyl, c, side, geo.arc[i], dh), geo.unit_at_exit[i], atol=1e-9)
    np.testing.assert_allclose(_helix_tangent(cyl, d, side, geo.arc[i], dh), -geo.unit_at_anchor[i], atol=1e-9)


def _step(a, b, cyl, mem):
    a2, b2 = np.atleast_2d(a), np.atleast_2d(b)
    mem = update_memory(a2, b2, cyl, mem)
    return cable_geometry(a2, b2, cyl, mem), mem


# --------------------------------------------------------------------------------------- tests
def test_side_rule_passing_below_centre_is_counter_clockwise():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.1, length=1.0)
    d, eps = 2.0, 0.02
    a, b = np.array([[-d, -eps, 0.0]]), np.array([[d, -eps, 0.0]])
    geo, mem = _step(a, b, cyl, WrapMemory.unwrapped(1))
    assert mem.side.tolist() == [1] and geo.wrapped.tolist() == [True]
    phi_c = math.atan2(geo.point_c[0, 1], geo.point_c[0, 0])
    phi_d = math.atan2(geo.point_d[0, 1], geo.point_d[0, 0])
    assert abs(phi_c + math.pi / 2) < 0.1 and abs(phi_d + math.pi / 2) < 0.1
    assert phi_c < -math.pi / 2 < phi_d  # C on A's side, D on B's side, CCW from C to D
    assert geo.arc[0] == pytest.approx(mem.arc[0]) and 0 < geo.arc[0] < 0.2
    # Passing above the centre -> clockwise; flipping the axis flips the sign too.
    _, mem_above = _step(a * [1, -1, 1], b * [1, -1, 1], cyl, WrapMemory.unwrapped(1))
    assert mem_above.side.tolist() == [-1]
    flipped = Cylinder(center=ORIGIN, axis=-Z, radius=0.1, length=1.0)
    geo_f, mem_f = _step(a, b, flipped, WrapMemory.unwrapped(1))
    assert mem_f.side.tolist() == [-1]
    np.testing.assert_allclose(geo_f.point_c, geo.point_c, atol=1e-12)
    np.testing.assert_allclose(geo_f.length, geo.length, rtol=0, atol=1e-12)


def test_tangency_and_numerical_minimum_random_configurations():
    rng = np.random.default_rng(1234)
    for _ in range(12):
        cyl, a, b = _random_wrapped_config(rng)
        geo, mem = _step(a, b, cyl, WrapMemory.unwrapped(1))
        assert geo.wrapped[0] and mem.side[0] != 0
        _check_wrapped_cable(geo, 0, a, b, cyl, int(mem.side[0]))
        assert geo.length[0] > geo.straight_length[0]
        assert geo.straight_length[0] == pytest.approx(np.linalg.norm(a - b), abs=1e-12)
        numeric = _numerical_length(a, b, cyl, int(mem.side[0]), geo.point_c[0], geo.point_d[0], geo.arc[0], rng)
        assert abs(geo.length[0] - numeric) < 1e-6


def test_continuity_through_onset_and_unwrap():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.05, length=0.6)
    a = np.array([-2.0, 0.0, 0.1])
    step = 2e-4
    ys = np.concatenate([np.arange(-0.3, 0.1, step), np.arange(0.1, -0.3, -step)])
    mem = WrapMemory.unwrapped(1)
    lengths, units, wrapped, sides = [], [], [], []
    for y in ys:
        b = np.array([1.5, y, -0.1])
        geo, mem = _step(a, b, cyl, mem)
        lengths.append(geo.length[0])
        units.append(geo.unit_at_anchor[0])
        wrapped.append(bool(geo.wrapped[0]))
        sides.append(int(mem.side[0]))
    wrapped_arr = np.array(wrapped)
    transitions = np.flatnonzero(np.diff(wrapped_arr.astype(int)))
    assert not wrapped_arr[0] and not wrapped_arr[-1]
    assert len(transitions) == 2  # one onset, one unwrap
    assert set(sides) == {0, 1}  # below the axis: counter-clockwise, never switches side
    dl = np.abs(np.diff(lengths))
    du = np.linalg.norm(np.diff(np.array(units), axis=0), axis=1)
    assert dl.max() <= 1.05 * step  # path length is 1-Lipschitz in B
    assert du.max() <= 3.0 * step / 1.4  # |B - D| >= 1.4 m in this sweep
    # The transition steps are no rougher than the ordinary ones.
    ordinary = np.delete(du, transitions)
    assert du[transitions].max() <= 2.0 * ordinary.max()


def test_advance_wrap_equals_update_then_geometry_through_onset_and_unwrap():
    """The plant's one-pass step end (advance_wrap) against update_memory followed by
    cable_geometry with the new memory, and the RK-stage anchor_unit against the geometry, on a
    sweep of two cables (one wraps and unwraps, one never touches) - bit for bit."""
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.05, length=0.6)
    a = np.array([[-2.0, 0.0, 0.1], [-2.0, 1.0, 0.1]])
    mem = WrapMemory.unwrapped(2)
    seen = set()
    for y in np.concatenate([np.arange(-0.3, 0.1, 2e-3), np.arange(0.1, -0.3, -2e-3)]):
        b = np.array([[1.5, y, -0.1], [1.5, 1.0 + y, -0.1]])
        new_mem, geo = advance_wrap(a, b, cyl, mem)
        ref_mem = update_memory(a, b, cyl, mem)
        ref_geo = cable_geometry(a, b, cyl, ref_mem)
        np.testing.assert_array_equal(new_mem.side, ref_mem.side)
        np.testing.assert_array_equal(new_mem.arc, ref_mem.arc)
        for name in (
            "length",
            "straight_length",
            "unit_at_anchor",
            "unit_at_exit",
            "wrapped",
            "point_c",
            "point_d",
            "arc",
        ):
            np.testing.assert_array_equal(getattr(geo, name), getattr(ref_geo, name), err_msg=name)
        for i, side in enumerate(new_mem.side.tolist()):
            if side:
                unit = anchor_unit(a[i].tolist(), b[i].tolist(), cyl, side, float(new_mem.arc[i]))
                np.testing.assert_array_equal(unit, geo.unit_at_anchor[i])
        seen.add(tuple(geo.wrapped.tolist()))
        mem = new_mem
    assert seen == {(False, False), (True, False)}


def test_side_kept_past_the_axis_and_arc_beyond_pi():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.1, length=2.0)
    a = np.array([-1.0, 0.0, 0.0])
    rng = np.random.default_rng(7)
    mem = WrapMemory.unwrapped(1)
    onset_side, checked = None, 0
    checkpoints = (-0.05, -1.0, -2.0, -3.0)
    for beta in np.arange(0.6, -3.6, -0.002):
        b = np.array([0.6 * math.cos(beta), 0.6 * math.sin(beta), 0.1])
        geo, mem = _step(a, b, cyl, mem)
        if onset_side is None:
            if mem.side[0] != 0:
                onset_side = int(mem.side[0])
                assert onset_side == -1  # arrived from above the axis: clockwise
            continue
        assert mem.side[0] == onset_side and geo.wrapped[0]
        straight_side = np.sign((b[0] - a[0]) * (-a[1]) - (b[1] - a[1]) * (-a[0]))
        if checked < len(checkpoints) and beta <= checkpoints[checked]:
            # The straight line now passes on the other side of the axis.
            assert straight_side == -onset_side
            numeric = _numerical_length(a, b, cyl, onset_side, geo.point_c[0], geo.point_d[0], geo.arc[0], rng)
            assert abs(geo.length[0] - numeric) < 1e-6
            _check_wrapped_cable(geo, 0, a, b, cyl, onset_side)
            if checked == 0:
                # The straight segment still cuts the cylinder, on the other side of the axis:
                # without the memory the onset rule would pick the other (shorter) side.
                fresh_geo, fresh = _step(a, b, cyl, WrapMemory.unwrapped(1))
                assert fresh.side[0] == -onset_side
                assert fresh_geo.length[0] < geo.length[0]
            checked += 1
    assert onset_side == -1 and checked == len(checkpoints)
    assert geo.arc[0] > math.pi + 0.5
    _check_wrapped_cable(geo, 0, a, b, cyl, onset_side)
    numeric = _numerical_length(a, b, cyl, onset_side, geo.point_c[0], geo.point_d[0], geo.arc[0], rng)
    assert abs(geo.length[0] - numeric) < 1e-6
    assert geo.length[0] > geo.straight_length[0]


def test_finite_length_no_wrap_beyond_end():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.05, length=0.4)
    mem0 = WrapMemory.unwrapped(2)
    # Cable 0 passes above the end; cable 1 cuts only the top rim: tangent contacts off the end.
    a = np.array([[-1.0, -0.02, 0.3], [-1.0, -0.03, 0.0]])
    b = np.array([[1.0, -0.02, 0.3], [1.0, -0.03, 0.4]])
    samples = a[1] + np.linspace(0, 1, 20001)[:, None] * (b[1] - a[1])
    inside = (np.hypot(samples[:, 0], samples[:, 1]) < cyl.radius) & (np.abs(samples[:, 2]) <= 0.2)
    assert inside.any()  # cable 1 really intersects the body
    geo, mem = _step(a, b, cyl, mem0)
    assert mem.side.tolist() == [0, 0] and not geo.wrapped.any()
    np.testing.assert_allclose(geo.length, np.linalg.norm(a - b, axis=1), atol=1e-12)


def test_finite_length_unwraps_when_contact_leaves_end():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.05, length=0.4)
    a = np.array([-1.0, -0.02, 0.0])
    mem = WrapMemory.unwrapped(1)
    last_wrapped_h = None
    unwrapped_at = None
    for z in np.arange(0.0, 0.6, 0.002):
        b = np.array([1.0, -0.02, z])
        prev = mem
        geo, mem = _step(a, b, cyl, mem)
        if z == 0.0:
            assert mem.side[0] == 1 and geo.wrapped[0]
        if mem.side[0] != 0:
            assert geo.wrapped[0]
            last_wrapped_h = max(geo.point_c[0, 2], geo.point_d[0, 2])
            assert last_wrapped_h <= 0.2 + 1e-12
        elif unwrapped_at is None:
            unwrapped_at = z
            # With the stale memory, cable_geometry also returns the straight cable.
            stale = cable_geometry(a[None], b[None], cyl, prev)
            assert not stale.wrapped[0] and stale.length[0] == pytest.approx(np.linalg.norm(a - b), abs=1e-12)
            break
    assert unwrapped_at is not None and 0.0 < unwrapped_at < 0.45
    assert last_wrapped_h > 0.19


def test_side_zero_and_no_cylinder_are_straight():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.1, length=1.0)
    a, b = np.array([[-2.0, -0.02, 0.0]]), np.array([[2.0, -0.02, 0.0]])
    geo = cable_geometry(a, b, cyl, WrapMemory.unwrapped(1))  # intersects, but side == 0
    assert not geo.wrapped[0] and geo.length[0] == pytest.approx(4.0)
    np.testing.assert_allclose(geo.point_c, a)
    np.testing.assert_allclose(geo.point_d, b)
    np.testing.assert_allclose(geo.unit_at_anchor[0], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(geo.unit_at_exit[0], [1, 0, 0], atol=1e-15)
    mem = update_memory(a, b, cyl, WrapMemory.unwrapped(1))
    assert mem.side[0] == 1
    geo_none = cable_geometry(a, b, None, mem)
    assert not geo_none.wrapped[0] and geo_none.arc[0] == 0.0
    assert update_memory(a, b, None, mem).side.tolist() == [0]
    assert obstacle_force(geo_none, a, b, np.array([100.0])).tolist() == [0.0, 0.0, 0.0]


def test_obstacle_force_sum_and_symmetric_direction():
    rng = np.random.default_rng(99)
    cyl, a0, b0 = _random_wrapped_config(rng)
    far = cyl.center + 5.0 * _basis(cyl.axis)[0]
    a = np.array([a0, far + [0, 0, 1.0], far + [1.0, 0, 0]])
    b = np.array([b0, far, far + [1.0, 1.0, 0]])
    # A second wrapped cable: same segment shifted along the axis (still on the body).
    a = np.vstack([a, a0 + 0.3 * cyl.axis])
    b = np.vstack([b, b0 + 0.3 * cyl.axis])
    tau = np.array([120.0, 1e6, 1e6, 45.0])
    geo, _ = _step(a, b, cyl, WrapMemory.unwrapped(4))
    assert geo.wrapped.tolist() == [True, False, False, True]
    expected = np.zeros(3)
    for i in (0, 3):
        c, d = geo.point_c[i], geo.point_d[i]
        expected += tau[i] * ((a[i] - c) / np.linalg.norm(a[i] - c) + (b[i] - d) / np.linalg.norm(b[i] - d))
    force = obstacle_force(geo, a, b, tau)
    np.testing.assert_allclose(force, expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(
        force, -(tau[[0, 3]] @ (geo.unit_at_exit[[0, 3]] + geo.unit_at_anchor[[0, 3]])), rtol=1e-12, atol=1e-9
    )
    # Symmetric in-plane wrap below the centre: force along +y, |F| = 2 tau sin(dphi / 2).
    sym = Cylinder(center=ORIGIN, axis=Z, radius=0.1, length=1.0)
    a_s, b_s = np.array([[-1.0, -0.05, 0.0]]), np.array([[1.0, -0.05, 0.0]])
    geo_s, _ = _step(a_s, b_s, sym, WrapMemory.unwrapped(1))
    f = obstacle_force(geo_s, a_s, b_s, np.array([200.0]))
    assert f[1] > 0 and abs(f[0]) < 1e-9 and abs(f[2]) < 1e-9
    assert f[1] == pytest.approx(2 * 200.0 * math.sin(geo_s.arc[0] / 2), rel=1e-12)


def test_wrapped_path_polyline():
    cyl = Cylinder(center=ORIGIN, axis=Z, radius=0.1, length=1.0)
    a, b = np.array([-1.0, -0.05, -0.2]), np.array([1.0, -0.05, 0.3])
    geo, mem = _step(a, b, cyl, WrapMemory.unwrapped(1))
    path = wrapped_path(a, b, cyl, int(mem.side[0]), float(mem.arc[0]), n_points=200)
    assert path.shape == (202, 3)
    np.testing.assert_allclose(path[0], a)
    np.testing.assert_allclose(path[-1], b)
    np.testing.assert_allclose(path[1], geo.point_c[0], atol=1e-12)
    np.testing.assert_allclose(path[-2], geo.point_d[0], atol=1e-12)
    np.testing.assert_allclose(np.hypot(path[1:-1, 0], path[1:-1, 1]), 0.1, atol=1e-12)
    poly = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert poly == pytest.approx(geo.length[0], abs=1e-6)
    assert wrapped_path(a, b, cyl, 0, 0.0).shape == (2, 3)
    assert wrapped_path(a, b, None, 1, 0.1).shape == (2, 3)
    # Remembered side but the straight line has left the cylinder (dphi <= 0): straight.
    assert wrapped_path(a + [0, -0.5, 0], b + [0, -0.5, 0], cyl, 1, 0.1).shape == (2, 3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"center": [0.0, np.nan, 0.0]}, "center"),
        ({"center": [0.0, 0.0]}, "center"),
        ({"axis": [0.0, 0.0, 0.0]}, "axis"),
        ({"axis": [0.0, np.inf, 1.0]}, "axis"),
        ({"axis": [[0.0, 0.0, 1.0]]}, "axis"),
        ({"radius": 0.0}, "radius"),
        ({"radius": -0.1}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"length": 0.0}, "length"),
        ({"length": float("inf")}, "length"),
    ],
)
def test_bad_cylinder_inputs(kwargs, field):
    args = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0], "radius": 0.1, "length": 0.5}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        Cylinder(**args)


def test_cylinder_normalises_axis_and_memory_is_immutable():
    cyl = Cylinder(center=[1.0, 2.0, 3.0], axis=[0.0, 0.0, 2.0], radius=0.1, length=0.5)
    np.testing.assert_allclose(cyl.axis, Z)
    assert isinstance(cyl.center, np.ndarray) and cyl.radius == 0.1
    mem = WrapMemory.unwrapped(8)
    assert mem.side.shape == (8,) and mem.arc.shape == (8,) and not mem.side.any()
    with pytest.raises(ValueError):
        mem.side[0] = 1
