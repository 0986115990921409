"""Cable wrapping on a finite cylindrical obstacle (docs/design.md §5), pure numpy + math.

The obstacle is a finite circular cylinder (a human arm): centre ``c`` [m], unit axis ``a``,
radius ``r`` [m] and length ``L`` [m]. Cable ``i`` runs from its pulley exit point ``A_i``
(fixed in the world) to its platform anchor ``B_i``. While the cable is wrapped it follows the
shortest path ``A -> C -> helix on the cylinder surface -> D -> B`` on the side it arrived from,
with the free segments tangent to the surface at ``C`` and ``D`` (tangency, equation (2)):
``(C - A) . n_C = 0`` and ``(D - B) . n_D = 0``, ``n`` the outward radial normal; each free segment
also continues the helix tangent (frictionless, quasi-static cable).

Closed form. With an orthonormal right-handed basis ``(e1, e2, a)`` the points are projected
onto the plane through ``c`` normal to ``a``: 2D points ``A'``, ``B'`` and axial heights ``hA``,
``hB`` (relative to ``c``). For the wrap direction ``s`` (+1 counter-clockwise about ``a``,
-1 clockwise)::

    theta_X = atan2(X'),  alpha_X = acos(r / |X'|),  t_X = sqrt(|X'|^2 - r^2)   (X = A, B)
    phi_C = theta_A + s alpha_A,  phi_D = theta_B - s alpha_B
    dphi  = s (phi_D - phi_C)  (+ 2 pi k, the representative closest to the previous dphi)
    L2    = t_A + r dphi + t_B                       (unrolled in-plane length)
    h_C   = hA + (hB - hA) t_A / L2,  h_D = hA + (hB - hA) (t_A + r dphi) / L2
    length = sqrt(L2^2 + (hB - hA)^2)

Tracking the ``2 pi`` representative lets a cable pushed past the axis keep its side, so
``dphi`` may exceed ``pi``. A wrapped cable unwraps when ``dphi <= 0`` (the straight segment is
tangent to the cylinder again, the length is continuous there) or when a contact height leaves
``[-L/2, L/2]`` (the cable slips off an end; this model then snaps to the straight cable and
does not model wrapping over the end cap's rim).

Onset: a cable that is not wrapped starts wrapping when the straight segment ``AB`` intersects
the finite solid cylinder. Its side is ``s = sign(cross2D(B' - A', O' - A'))`` (``O'`` the
projected centre): the cable goes counter-clockwise when the axis lies to the left of the
directed line ``A' -> B'`` (``s = +1`` when the segment passes exactly through the axis).

Force of cable ``i`` on the obstacle: ``tau_i (u_{C->A} + u_{D->B})`` (unit vectors).

Only unwrapped geometry is vectorised over the cables; the (usually 0 or 1) wrapped cables use
scalar ``math`` code, which is faster than numpy on scalars. No ROS dependency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cdpr_model.kinematics import row_norms

__all__ = [
    "CableGeometry",
    "Cylinder",
    "WrapMemory",
    "advance_wrap",
    "advance_wrap_points",
    "anchor_unit",
    "cable_geometry",
    "obstacle_force",
    "update_memory",
    "wrapped_path",
]

_TWO_PI = 2.0 * math.pi


def _finite_vector3(value: object, name: str) -> tuple[float, float, float]:
    """Return ``value`` as three finite floats or raise ``ValueError`` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Cylinder.{name} must be a 3-vector of floats, got {value!r}") from exc
    if arr.shape != (3,):
        raise ValueError(f"Cylinder.{name} must have shape (3,), got shape {arr.shape}")
    x, y, z = arr.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"Cylinder.{name} must be finite, got {arr.tolist()}")
    return x, y, z


def _positive_scalar(value: object, name: str) -> float:
    """Return ``value`` as a finite float > 0 or raise ``ValueError`` naming ``name``."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Cylinder.{name} must be a float, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"Cylinder.{name} must be finite and > 0, got {v!r}")
    return v


@dataclass(frozen=True, eq=False)
class Cylinder:
    """Finite cylindrical obstacle at one instant (the caller builds one per time; it may move).

    Attributes:
        center: (3,) centre of the cylinder [m], world frame.
        axis: (3,) axis direction, normalised to unit length on construction [-].
        radius: radius r > 0 [m].
        length: length L > 0 [m]; the body spans axial heights [-L/2, L/2] about ``center``.

    Raises:
        ValueError: naming the field, if a vector is not a finite (3,) vector, the axis is zero,
            or ``radius``/``length`` are not finite and > 0.
    """

    center: np.ndarray
    axis: np.ndarray
    radius: float
    length: float
    # Derived (not part of the constructor): right-handed basis (e1, e2, axis) as the columns of
    # a (3, 3) matrix, and the same data as plain floats for the scalar closed form.
    _basis: np.ndarray = field(init=False, repr=False, compare=False)
    _scalars: tuple[float, ...] = field(init=False, repr=False, compare=False)
    # projections (x', y', h) of point sets already seen (the fixed exit points A), keyed by their bytes
    _projections: dict[bytes, list[Projected]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cx, cy, cz = _finite_vector3(self.center, "center")
        ax, ay, az = _finite_vector3(self.axis, "axis")
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if norm < 1e-12:
            raise ValueError(f"Cylinder.axis must be non-zero, got norm {norm!r}")
        ax, ay, az = ax / norm, ay / norm, az / norm
        radius = _positive_scalar(self.radius, "radius")
        length = _positive_scalar(self.length, "length")
        # e1: cross(axis, reference) with the world axis least parallel to ``axis``.
        if abs(ax) <= abs(ay) and abs(ax) <= abs(az):
            rx, ry, rz = 1.0, 0.0, 0.0
        elif abs(ay) <= abs(az):
            rx, ry, rz = 0.0, 1.0, 0.0
        else:
            rx, ry, rz = 0.0, 0.0, 1.0
        ux, uy, uz = ay * rz - az * ry, az * rx - ax * rz, ax * ry - ay * rx
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux / un, uy / un, uz / un
        # e2 = axis x e1 so that (e1, e2, axis) is right handed (counter-clockwise about axis).
        vx, vy, vz = ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux
        center = np.array([cx, cy, cz])
        axis = np.array([ax, ay, az])
        center.flags.writeable = False
        axis.flags.writeable = False
        basis = np.array([[ux, vx, ax], [uy, vy, ay], [uz, vz, az]])
        basis.flags.writeable = False
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "axis", axis)
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "_basis", basis)
        object.__setattr__(
            self,
            "_scalars",
            (cx, cy, cz, ux, uy, uz, vx, vy, vz, ax, ay, az, radius, 0.5 * length),
        )
        object.__setattr__(self, "_projections", {})

    def projected(self, points: np.ndarray) -> list[Projected]:
        """(x', y', h) of each row of `points` (m, 3) [m] in the cylinder frame (_project), memoised
        per point set (the exit points A are the same every step; at most 4 sets are kept)."""
        key = points.tobytes()
        found = self._projections.get(key)
        if found is None:
            if len(self._projections) >= 4:
                self._projections.clear()
            found = [_project(point, self) for point in points.tolist()]
            self._projections[key] = found
        return found


@dataclass(frozen=True, eq=False)
class WrapMemory:
    """Per-cable wrap-side memory (immutable) for ``m`` cables.

    Attributes:
        side: (m,) int; 0 = not wrapped, +1 = wrapped counter-clockwise about the cylinder axis,
            -1 = clockwise.
        arc: (m,) float; last wrap angle dphi [rad] (0 when not wrapped), used to pick the
            continuous ``2 pi`` representative of the next dphi.
    """

    side: np.ndarray
    arc: np.ndarray

    def __post_init__(self) -> None:
        side = np.array(self.side, dtype=np.int64).reshape(-1)
        arc = np.array(self.arc, dtype=float).reshape(-1)
        if side.shape != arc.shape:
            raise ValueError(
                f"WrapMemory.side and arc must have the same length, got {side.shape[0]} and {arc.shape[0]}"
            )
        if side.size and (side.min() < -1 or side.max() > 1):
            raise ValueError(f"WrapMemory.side entries must be -1, 0 or +1, got {side.tolist()}")
        side.flags.writeable = False
        arc.flags.writeable = False
        object.__setattr__(self, "side", side)
        object.__setattr__(self, "arc", arc)

    @staticmethod
    def unwrapped(m: int) -> WrapMemory:
        """Memory of ``m`` cables none of which is wrapped."""
        return WrapMemory(side=np.zeros(m, dtype=np.int64), arc=np.zeros(m))


@dataclass(frozen=True, eq=False)
class CableGeometry:
    """Cable paths of ``m`` cables at one configuration.

    Attributes:
        length: (m,) true path length [m] (A -> C -> helix -> D -> B when wrapped).
        straight_length: (m,) straight length |A - B| [m].
        unit_at_anchor: (m, 3) unit vector from B along its free segment (towards D if wrapped,
            else towards A) [-]; the cable pulls the platform along it.
        unit_at_exit: (m, 3) unit vector from A along its free segment (towards C if wrapped,
            else towards B) [-].
        wrapped: (m,) bool, True where the wrapped closed form is in use.
        point_c: (m, 3) contact point near A [m], world (A if not wrapped).
        point_d: (m, 3) contact point near B [m], world (B if not wrapped).
        arc: (m,) wrap angle dphi [rad], 0 if not wrapped.
    """

    length: np.ndarray
    straight_length: np.ndarray
    unit_at_anchor: np.ndarray
    unit_at_exit: np.ndarray
    wrapped: np.ndarray
    point_c: np.ndarray
    point_d: np.ndarray
    arc: np.ndarray


def _memory(side: list[int], arc: list[float]) -> WrapMemory:
    """Build a :class:`WrapMemory` from validated Python lists without re-validation (fast)."""
    side_arr = np.array(side, dtype=np.int64)
    arc_arr = np.array(arc, dtype=float)
    side_arr.flags.writeable = False
    arc_arr.flags.writeable = False
    mem = object.__new__(WrapMemory)
    object.__setattr__(mem, "side", side_arr)
    object.__setattr__(mem, "arc", arc_arr)
    return mem


# Result of the scalar closed form: (length, dphi, C, D, u_exit, u_anchor, phi_C, h_C, h_D)
_Wrap = tuple[
    float,
    float,
    tuple[float, float, float],
    tuple[float, float, float],
    tuple[float, float, float],
    tuple[float, float, float],
    float,
    float,
    float,
]


Projected = tuple[float, float, float]  # (x', y', h): a point in the cylinder frame (e1, e2, axis) about c [m]


def _project(point: Sequence[float], cyl: Cylinder) -> Projected:
    """(x', y', h) of a world point (3 floats) [m]: its coordinates along e1, e2 and the axis, about c."""
    cx, cy, cz, ux, uy, uz, vx, vy, vz, ax, ay, az, _, _ = cyl._scalars
    px, py, pz = point[0] - cx, point[1] - cy, point[2] - cz
    return px * ux + py * uy + pz * uz, px * vx + py * vy + pz * vz, px * ax + py * ay + pz * az


def _contact(
    xa: float, ya: float, ha: float, xb: float, yb: float, hb: float, r: float, half: float, s: int, arc_prev: float
) -> tuple[float, float, float, float, float, float, float, float, float] | None:
    """Tangent points of a cable wrapped on side ``s``, in the cylinder frame (scalar ``math``).

    Args:
        xa, ya, ha: exit point A in the cylinder frame [m] (radial plane x, y; height h on the axis).
        xb, yb, hb: anchor B in the cylinder frame [m].
        r, half: the cylinder's radius and half length [m].
        s: wrap direction, +1 counter-clockwise about the axis or -1.
        arc_prev: previous dphi [rad]; the ``2 pi`` representative closest to it is used.

    Returns:
        ``(phi_C, phi_D, dphi, t_A, t_B, l2, dh, h_C, h_D)``: the tangent points' angles [rad], the
        wrapped angle, the free segments' lengths in projection [m], the unrolled length
        ``t_A + r dphi + t_B`` and the height difference ``h_B - h_A`` [m], the contact heights on
        the helix (a straight line on the unrolled cylinder) [m]; ``None`` when A or B is inside the
        circle in projection, ``dphi <= 0`` or a contact height is outside ``[-L/2, L/2]``.
    """
    rho2_a = xa * xa + ya * ya
    rho2_b = xb * xb + yb * yb
    r2 = r * r
    if rho2_a <= r2 or rho2_b <= r2:
        return None
    phi_c = math.atan2(ya, xa) + s * math.acos(r / math.sqrt(rho2_a))
    phi_d = math.atan2(yb, xb) - s * math.acos(r / math.sqrt(rho2_b))
    raw = s * (phi_d - phi_c)
    dphi = raw + _TWO_PI * round((arc_prev - raw) / _TWO_PI)
    if dphi <= 0.0:
        return None
    t_a = math.sqrt(rho2_a - r2)
    t_b = math.sqrt(rho2_b - r2)
    arc_len = r * dphi
    l2 = t_a + arc_len + t_b
    dh = hb - ha
    h_c = ha + dh * t_a / l2
    h_d = ha + dh * (t_a + arc_len) / l2
    if h_c > half or h_c < -half or h_d > half or h_d < -half:
        return None
    return phi_c, phi_d, dphi, t_a, t_b, l2, dh, h_c, h_d


def _closed_form(
    a_pt: Sequence[float],
    b_pt: Sequence[float],
    cyl: Cylinder,
    s: int,
    arc_prev: float,
    a_proj: Projected | None = None,
) -> _Wrap | None:
    """Wrapped path of one cable on side ``s`` (scalar ``math`` code).

    Args:
        a_pt: exit point A as 3 floats [m], world.
        b_pt: anchor B as 3 floats [m], world.
        cyl: the obstacle.
        s: wrap direction, +1 counter-clockwise about the axis or -1.
        arc_prev: previous dphi [rad]; the ``2 pi`` representative closest to it is used.
        a_proj: ``_project(a_pt, cyl)`` when the caller has it (the same numbers).

    Returns:
        ``(length, dphi, C, D, u_exit, u_anchor, phi_C, h_C, h_D)`` (metres, radians, unit
        vectors from A towards C and from B towards D), or ``None`` when the cable is not wrapped
        at this configuration: ``dphi <= 0``, a contact height outside ``[-L/2, L/2]``, or A or B
        inside the cylinder's circle in projection (no tangent exists).
    """
    cx, cy, cz, ux, uy, uz, vx, vy, vz, ax, ay, az, r, half = cyl._scalars
    xa, ya, ha = _project(a_pt, cyl) if a_proj is None else a_proj
    xb, yb, hb = _project(b_pt, cyl)  # the same operations as on A
    contact = _contact(xa, ya, ha, xb, yb, hb, r, half, s, arc_prev)
    if contact is None:
        return None
    phi_c, phi_d, dphi, t_a, t_b, l2, dh, h_c, h_d = contact
    cos_c, sin_c = r * math.cos(phi_c), r * math.sin(phi_c)
    cos_d, sin_d = r * math.cos(phi_d), r * math.sin(phi_d)
    c_pt = (
        cx + cos_c * ux + sin_c * vx + h_c * ax,
        cy + cos_c * uy + sin_c * vy + h_c * ay,
        cz + cos_c * uz + sin_c * vz + h_c * az,
    )
    d_pt = (
        cx + cos_d * ux + sin_d * vx + h_d * ax,
        cy + cos_d * uy + sin_d * vy + h_d * ay,
        cz + cos_d * uz + sin_d * vz + h_d * az,
    )
    # Free segment lengths from the unrolled triangle (exact, no cancellation).
    inv_ac = 1.0 / math.sqrt(t_a * t_a + (h_c - ha) ** 2)
    inv_bd = 1.0 / math.sqrt(t_b * t_b + (hb - h_d) ** 2)
    u_exit = ((c_pt[0] - a_pt[0]) * inv_ac, (c_pt[1] - a_pt[1]) * inv_ac, (c_pt[2] - a_pt[2]) * inv_ac)
    u_anchor = ((d_pt[0] - b_pt[0]) * inv_bd, (d_pt[1] - b_pt[1]) * inv_bd, (d_pt[2] - b_pt[2]) * inv_bd)
    length = math.sqrt(l2 * l2 + dh * dh)
    return length, dphi, c_pt, d_pt, u_exit, u_anchor, phi_c, h_c, h_d


def _segment_hits_cylinder(
    a_pt: Sequence[float], b_pt: Sequence[float], cyl: Cylinder, a_proj: Projected | None = None
) -> tuple[bool, int]:
    """Exact test whether segment AB intersects the finite solid cylinder, and the onset side.

    Returns:
        ``(hits, s)``: ``hits`` True when some point of the segment lies strictly inside the
        circle in projection at an axial height within ``[-L/2, L/2]``; ``s`` the side rule
        ``sign(cross2D(B' - A', O' - A'))`` (+1 when zero). ``a_proj``: ``_project(a_pt, cyl)``
        when the caller has it.
    """
    cx, cy, cz, ux, uy, uz, vx, vy, vz, ax, ay, az, r, half = cyl._scalars
    xa, ya, ha = _project(a_pt, cyl) if a_proj is None else a_proj
    pbx, pby, pbz = b_pt[0] - cx, b_pt[1] - cy, b_pt[2] - cz
    xb = pbx * ux + pby * uy + pbz * uz
    yb = pbx * vx + pby * vy + pbz * vz
    hb = pbx * ax + pby * ay + pbz * az
    cross = xa * yb - ya * xb  # == cross2D(B' - A', O' - A')
    s = 1 if cross >= 0.0 else -1
    dx, dy, dh = xb - xa, yb - ya, hb - ha
    lo, hi = 0.0, 1.0
    # In projection: |A' + t (B' - A')|^2 < r^2.
    qa = dx * dx + dy * dy
    qb = xa * dx + ya * dy
    qc = xa * xa + ya * ya - r * r
    if qa <= 1e-300:
        if qc >= 0.0:
            return False, s
    else:
        disc = qb * qb - qa * qc
        if disc <= 0.0:
            return False, s
        sq = math.sqrt(disc)
        lo = max(lo, (-qb - sq) / qa)
        hi = min(hi, (-qb + sq) / qa)
    # Axially: |hA + t (hB - hA)| <= L/2.
    if abs(dh) <= 1e-300:
        if abs(ha) > half:
            return False, s
    else:
        t1 = (-half - ha) / dh
        t2 = (half - ha) / dh
        if t1 > t2:
            t1, t2 = t2, t1
        lo = max(lo, t1)
        hi = min(hi, t2)
    return lo < hi, s


def _as_points(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (m, 3), got {arr.shape}")
    return arr


def cable_geometry(A: np.ndarray, B: np.ndarray, cylinder: Cylinder | None, memory: WrapMemory) -> CableGeometry:
    """Cable geometry with the given side memory, without changing the wrap set.

    Cables with ``memory.side != 0`` use the closed-form wrapped path on that side (the ``2 pi``
    representative of dphi closest to ``memory.arc``); if at this configuration their
    ``dphi <= 0`` or a contact leaves the finite length, that cable is returned straight.
    Cables with ``side == 0`` are straight even if the segment intersects the cylinder (onset is
    decided by :func:`update_memory` at the end of a plant step). ``cylinder=None`` gives all
    cables straight. Fast enough for Runge-Kutta stages (a few numpy calls plus scalar code for
    the wrapped cables).

    Args:
        A: (m, 3) cable exit points [m], world.
        B: (m, 3) platform anchor points [m], world; ``B_i != A_i``.
        cylinder: the obstacle at this time, or ``None``.
        memory: wrap-side memory of the ``m`` cables.

    Returns:
        The :class:`CableGeometry`.
    """
    A = _as_points(A, "A")
    B = _as_points(B, "B")
    side_list = memory.side.tolist()
    if len(side_list) != A.shape[0]:
        raise ValueError(f"memory has {len(side_list)} cables, A and B have {A.shape[0]}")
    solved = []
    if cylinder is not None and any(side_list):
        arc_prev = memory.arc.tolist()
        for i, s in enumerate(side_list):
            if s != 0:
                res = _closed_form(A[i].tolist(), B[i].tolist(), cylinder, s, arc_prev[i])
                if res is not None:
                    solved.append((i, res))
    return _assemble_geometry(A, B, solved)


def _assemble_geometry(A: np.ndarray, B: np.ndarray, solved: Sequence[tuple[int, _Wrap]]) -> CableGeometry:
    """CableGeometry with straight cables except the ``(i, closed form)`` pairs in ``solved``."""
    diff = A - B
    straight = row_norms(diff)
    u_anchor = diff / straight[:, None]
    m = straight.shape[0]
    length = straight.copy()
    u_exit = -u_anchor
    wrapped = np.zeros(m, dtype=bool)
    arc = np.zeros(m)
    point_c = A.copy()
    point_d = B.copy()
    for i, res in solved:
        length[i] = res[0]
        arc[i] = res[1]
        point_c[i] = res[2]
        point_d[i] = res[3]
        u_exit[i] = res[4]
        u_anchor[i] = res[5]
        wrapped[i] = True
    geometry = object.__new__(CableGeometry)  # the dataclass's fields without its frozen __init__ (8 setattr calls)
    geometry.__dict__.update(
        length=length,
        straight_length=straight,
        unit_at_anchor=u_anchor,
        unit_at_exit=u_exit,
        wrapped=wrapped,
        point_c=point_c,
        point_d=point_d,
        arc=arc,
    )
    return geometry


def anchor_unit(
    a_pt: Sequence[float],
    b_pt: Sequence[float],
    cylinder: Cylinder,
    side: int,
    arc_prev: float,
    a_proj: Projected | None = None,
) -> tuple[float, float, float] | None:
    """``unit_at_anchor`` of one cable wrapped on ``side`` (rules of :func:`cable_geometry`), or
    ``None`` when it is straight at this configuration; for Runge-Kutta stages.

    Args:
        a_pt, b_pt: exit point A and anchor B as 3 floats [m], world.
        cylinder: the obstacle at this time.
        side: the memory's wrap direction (+1 or -1); arc_prev: the memory's dphi [rad].
        a_proj: A in the cylinder frame when the caller has it (``Cylinder.projected``).

    Returns:
        The unit vector from B towards D (world) as 3 floats, or ``None``.
    """
    cx, cy, cz, ux, uy, uz, vx, vy, vz, ax, ay, az, r, half = cylinder._scalars
    # _closed_form's operations on the same values, only those u_anchor and the validity need
    # (no C, u_exit or length): the same floats, bit for bit
    xa, ya, ha = _project(a_pt, cylinder) if a_proj is None else a_proj
    xb, yb, hb = _project(b_pt, cylinder)  # the same operations as on A
    contact = _contact(xa, ya, ha, xb, yb, hb, r, half, side, arc_prev)
    if contact is None:
        return None
    _, phi_d, _, _, t_b, _, _, _, h_d = contact
    cos_d, sin_d = r * math.cos(phi_d), r * math.sin(phi_d)
    inv_bd = 1.0 / math.sqrt(t_b * t_b + (hb - h_d) ** 2)
    return (
        (cx + cos_d * ux + sin_d * vx + h_d * ax - b_pt[0]) * inv_bd,
        (cy + cos_d * uy + sin_d * vy + h_d * ay - b_pt[1]) * inv_bd,
        (cz + cos_d * uz + sin_d * vz + h_d * az - b_pt[2]) * inv_bd,
    )


def update_memory(A: np.ndarray, B: np.ndarray, cylinder: Cylinder | None, memory: WrapMemory) -> WrapMemory:
    """Update the wrap-side memory at the end of a plant step.

    * Onset: a cable with ``side == 0`` whose straight segment now intersects the finite
      cylinder gets the side ``s = sign(cross2D(B' - A', O' - A'))`` and its closed-form dphi
      (principal value); it stays unwrapped if that closed form is not valid (dphi <= 0 or a
      contact off the finite length, e.g. a segment cutting only an end of the cylinder).
    * Unwrap: a wrapped cable whose dphi <= 0 or whose contact leaves ``[-L/2, L/2]`` gets
      ``side = 0`` (it may wrap again from the next step on).
    * Otherwise the side is kept and the arc updated continuously (``2 pi`` representative
      closest to the previous arc, so dphi may exceed ``pi``).

    ``cylinder=None`` returns an all-unwrapped memory.

    Args:
        A: (m, 3) cable exit points [m], world.
        B: (m, 3) platform anchor points [m], world.
        cylinder: the obstacle at this time, or ``None``.
        memory: memory from the previous step.

    Returns:
        The new :class:`WrapMemory`.
    """
    return advance_wrap(A, B, cylinder, memory)[0]


def advance_wrap(
    A: np.ndarray, B: np.ndarray, cylinder: Cylinder | None, memory: WrapMemory
) -> tuple[WrapMemory, CableGeometry]:
    """:func:`update_memory` and :func:`cable_geometry` with the new memory in one pass (each
    wrapped cable's closed form is solved once): what the plant does at the end of every step.

    Returns:
        ``(new memory, geometry)``, identical to ``(update_memory(...), cable_geometry(A, B,
        cylinder, update_memory(...)))``.
    """
    A = _as_points(A, "A")
    B = _as_points(B, "B")
    m = A.shape[0]
    if memory.side.shape[0] != m:
        raise ValueError(f"memory has {memory.side.shape[0]} cables, A and B have {m}")
    if cylinder is None:
        return WrapMemory.unwrapped(m), _assemble_geometry(A, B, ())
    return advance_wrap_points(A, A.tolist(), B, cylinder, memory)


def advance_wrap_points(
    A: np.ndarray, a_all: list[list[float]], B: np.ndarray, cylinder: Cylinder, memory: WrapMemory
) -> tuple[WrapMemory, CableGeometry]:
    """:func:`advance_wrap` with an obstacle, for arrays already checked: A, B (m, 3) float [m],
    a_all = A.tolist() (the plant's fixed exit points: converted once), memory of m cables."""
    m = len(a_all)
    # Scalar loop: for m = 8 plain floats beat numpy on the per-cable onset test.
    side = memory.side.tolist()
    arc = memory.arc.tolist()
    b_all = B.tolist()
    a_proj = cylinder.projected(A)
    solved = []
    for i in range(m):
        a_i = a_all[i]
        b_i = b_all[i]
        if side[i] != 0:
            res = _closed_form(a_i, b_i, cylinder, side[i], arc[i], a_proj[i])
            if res is None:
                side[i] = 0
                arc[i] = 0.0
            else:
                arc[i] = res[1]
                solved.append((i, res))
            continue
        hits, s = _segment_hits_cylinder(a_i, b_i, cylinder, a_proj[i])
        if not hits:
            continue
        res = _closed_form(a_i, b_i, cylinder, s, 0.0, a_proj[i])
        if res is not None:
            side[i] = s
            arc[i] = res[1]
            solved.append((i, res))
    return _memory(side, arc), _assemble_geometry(A, B, solved)


def obstacle_force(geometry: CableGeometry, A: np.ndarray, B: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """Total force of the wrapped cables on the obstacle.

    ``F = sum_i wrapped_i * tau_i (u_{C_i -> A_i} + u_{D_i -> B_i})`` (frictionless contact:
    the resultant of the contact pressure equals the pull of the two free segments).

    Args:
        geometry: geometry of the ``m`` cables (from :func:`cable_geometry`).
        A: (m, 3) cable exit points [m], world.
        B: (m, 3) platform anchor points [m], world.
        tensions: (m,) cable tensions [N] (expected >= 0).

    Returns:
        (3,) force on the obstacle [N], world frame; zero when no cable is wrapped.
    """
    wrapped = np.asarray(geometry.wrapped, dtype=bool)
    if not wrapped.any():
        return np.zeros(3)
    A = _as_points(A, "A")[wrapped]
    B = _as_points(B, "B")[wrapped]
    tau = np.asarray(tensions, dtype=float).reshape(-1)[wrapped]
    to_a = A - geometry.point_c[wrapped]
    to_b = B - geometry.point_d[wrapped]
    # row norms as np.linalg.norm(axis=1) computes them for real rows (sqrt of the summed squares), without
    # its overhead
    u = (
        to_a / np.sqrt(np.add.reduce(to_a * to_a, axis=1))[:, None]
        + to_b / np.sqrt(np.add.reduce(to_b * to_b, axis=1))[:, None]
    )
    wrench: np.ndarray = tau @ u
    return wrench


def wrapped_path(
    A_i: np.ndarray, B_i: np.ndarray, cylinder: Cylinder | None, side: int, arc_prev: float, n_points: int = 16
) -> np.ndarray:
    """Polyline of one cable for visualisation.

    Args:
        A_i: (3,) exit point [m], world.
        B_i: (3,) anchor point [m], world.
        cylinder: the obstacle, or ``None``.
        side: wrap direction from the memory (0, +1, -1).
        arc_prev: previous dphi [rad] from the memory.
        n_points: number of helix samples from C to D inclusive (>= 2).

    Returns:
        (n_points + 2, 3) points ``A, C, ..., D, B`` [m] when wrapped, else (2, 3) ``A, B``.
    """
    a_pt = np.asarray(A_i, dtype=float).reshape(3)
    b_pt = np.asarray(B_i, dtype=float).reshape(3)
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    straight = np.stack([a_pt, b_pt])
    if cylinder is None or side == 0:
        return straight
    s = 1 if side > 0 else -1
    res = _closed_form(a_pt.tolist(), b_pt.tolist(), cylinder, s, float(arc_prev))
    if res is None:
        return straight
    dphi, phi_c, h_c, h_d = res[1], res[6], res[7], res[8]
    k = np.linspace(0.0, 1.0, n_points)
    phi = phi_c + s * dphi * k
    h = h_c + (h_d - h_c) * k
    e1, e2, ax = cylinder._basis.T
    r = cylinder.radius
    helix = cylinder.center + np.outer(r * np.cos(phi), e1) + np.outer(r * np.sin(phi), e2) + np.outer(h, ax)
    return np.vstack([a_pt, helix, b_pt])


if __name__ == "__main__":  # micro timing: python -m cdpr_sim.wrapping
    import timeit

    rng = np.random.default_rng(0)
    cyl = Cylinder(center=np.array([0.0, 0.0, 1.0]), axis=np.array([0.0, 1.0, 0.2]), radius=0.05, length=0.6)
    A_w = np.array(
        [[sx * 2.0, sy * 2.0, 3.0] for sx in (-1, 1) for sy in (-1, 1)]
        + [[sx * 2.0, sy * 2.0, 0.2] for sx in (-1, 1) for sy in (-1, 1)]
    )
    B_w = 0.2 * rng.standard_normal((8, 3)) + np.array([0.0, 0.0, 0.5])
    # Cable 0 from above through the obstacle: make it wrap.
    A_w[0] = [-1.0, 0.0, 2.0]
    B_w[0] = [1.0, 0.05, 0.02]
    none = WrapMemory.unwrapped(8)
    mem = update_memory(A_w, B_w, cyl, none)
    geo = cable_geometry(A_w, B_w, cyl, mem)
    print("wrapped:", geo.wrapped.astype(int), "arc:", np.round(geo.arc, 3))
    for label, fn in (
        ("cable_geometry, 1 wrapped", lambda: cable_geometry(A_w, B_w, cyl, mem)),
        ("cable_geometry, none wrapped", lambda: cable_geometry(A_w, B_w, cyl, none)),
        ("update_memory, 1 wrapped", lambda: update_memory(A_w, B_w, cyl, mem)),
        ("update_memory, onset check", lambda: update_memory(A_w, B_w, cyl, none)),
        ("Cylinder()", lambda: Cylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.05, 0.6)),
    ):
        runs = timeit.repeat(fn, number=2000, repeat=15)
        print(f"{label:32s} median {np.median(runs) / 2000 * 1e6:7.2f} us")
