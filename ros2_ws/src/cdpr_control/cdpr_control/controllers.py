"""Output-tracking controllers of the platform (docs/design.md §6) and the shared control tick.

Output y = [p; theta] (6,), y_dot = [v; T omega]; output dynamics (12): y_ddot = F_p + G_p u + d_y,
with u (m,) the cable tensions [N]. Error eta = [y - y_d; y_dot - yd_dot] (12,),
b = F_p + G_p u - yd_ddot (6,) the output-acceleration error along the chain eta_dot = F eta + G b.

Controllers (common interface ``compute(inputs: ControlInputs) -> ControlOutput``; :class:`ControlInputs`
holds the tick's time, state, bounds, reference and model terms W, F_p, G_p, y_dot):

- :class:`ClfQpController` with an ISS gain: RES-ISS-CLF-QP (17)/(18); decision z = (u, delta)
      minimise ||G_p u + F_p - yd_ddot||^2 + lambda ||u||^2 + p_delta delta^2
      s.t.     L_FV + L_GV b + (c3/eps) V_eps + (1/eps_bar) ||L_GV||^2 <= delta,
               tau_min <= u <= (I - S(t)) tau_max,  delta >= 0.
  Sign of the ISS term: the paper's printed (17) shows (1/eps_bar)||L_GV||^2 on the right-hand
  side, which would *weaken* the decrease condition. Here it is on the left, as in the ISS-CLF of
  Kolathaya et al. (RA-L 2018): it adds damping along L_GV and gives
  V_dot <= -(c3/eps) V_eps + (eps_bar/4) ||d||^2 for a disturbance d on the output acceleration.
- :class:`ClfQpController` without an ISS gain, eps = 1: the nominal CLF-QP.
  Weights (config/control.yaml): lambda = 1e-5 (G_p has rank 6 < m; the bias it puts on the
  output acceleration is 3.4e-3 m/s^2 at hover, 7 solver iterations; 1e-6 needs 33), p_delta =
  1e8 (the slack is ~ z / (2 p_delta) ~ 1e-8 1/s, i.e. zero in practice, when the row is
  feasible). The slack is solved for in delta_s = sqrt(p_delta) delta to keep the Hessian well
  conditioned.
- :class:`PidController`: Cartesian PID on y with acceleration feed-forward and inverse output
  dynamics (gravity and inertia compensation); its tensions come from the allocator only.

Variants (cdpr_control.variants, same interface): ``pid_matched`` and ``clf_qp_matched`` (gains
derived at start-up from RES-ISS-CLF-QP's effective gains, cdpr_control.gains) and
``res_iss_clf_qp_do`` (RES-ISS-CLF-QP with a disturbance observer).

:func:`control_inputs` evaluates the model terms (W, F_p, G_p from cdpr_model, straight cables at
the measured pose); :func:`controller_step` samples the reference, builds the inputs and runs a
controller; :func:`control_tick` adds the allocator (1). The
controller node, the allocator node and in-process closed loops all go through these functions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

# Same values as the cdpr_msgs/ControllerStatus constants (the core does not import messages).
from cdpr_common.topics import QP_INFEASIBLE, QP_MAX_ITER, QP_NOT_RUN, QP_SOLVED, QP_STALE_INPUT  # noqa: F401
from cdpr_model.description import DescriptionError, RobotDescription, read_yaml
from cdpr_model.distribution import distribute_tensions, largest_producible_scale
from cdpr_model.dynamics import output_dynamics, world_inertia
from cdpr_model.feasibility import hold_wrench
from cdpr_model.kinematics import euler_rate_to_omega, omega_to_euler_rate, rotation_zyx
from cdpr_model.qp import STATUS_MAX_ITER, STATUS_SOLVED, QPResult, QPSettings, solve_box_qp
from cdpr_model.types import (
    StraightGeometry,
    angular_velocity,
    linear_velocity,
    orientation,
    straight_geometry,
)

from .allocator import INFEASIBLE_FALLBACKS, AllocationResult, AllocatorSettings, TensionAllocator
from .clf import OUTPUT_DIM, ResClf
from .reference_clock import Path as ReferencePath
from .trajectory import Trajectory

_ROW_NORM_MIN = 1e-12  # |L_GV G_p| below which the CLF row is independent of u
_MINUS_INF = np.array([-np.inf])


class ControlConfigError(ValueError):
    """Invalid control configuration; the message names the field and the fix."""


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClfQpGains:
    """epsilon in (0, 1]: RES rate parameter; epsilon_bar > 0: ISS gain (None = no ISS term, the
    nominal CLF-QP); regularization: lambda [(m/s^2)^2 / N^2] on ||u||^2; slack_weight: p_delta on
    delta^2 [s^2]. The bundled values and their justification are in config/control.yaml."""

    epsilon: float
    epsilon_bar: float | None
    regularization: float
    slack_weight: float


@dataclass(frozen=True)
class PidGains:
    """Per output axis (x, y, z, roll, pitch, yaw): kp [1/s^2], ki [1/s^3], kd [1/s];
    integral_limit: bound on |integral of e| [m s, rad s] (anti-windup)."""

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    integral_limit: np.ndarray


@dataclass(frozen=True)
class ControlConfig:
    """Everything read from control.yaml (see the bundled file for the meaning of each field)."""

    care_q: float
    care_r: float
    res_iss_clf_qp: ClfQpGains
    clf_qp: ClfQpGains
    pid: PidGains
    lyapunov_epsilon: float
    qp: QPSettings
    allocator: AllocatorSettings
    source: str = ""
    observer_bandwidth: float = 20.0  # res_iss_clf_qp_do.observer_bandwidth [rad/s] (optional section)
    pid_feedback_saturation: bool = False  # pid.feedback_saturation (optional, default off): PidController's saturation


def _flag(section: Mapping[str, Any], path: str, key: str, default: bool) -> bool:
    """An optional true/false field (absent: `default`)."""
    value = section.get(key, default)
    if not isinstance(value, bool):
        raise ControlConfigError(f"control config field '{path}.{key}': must be true or false, got {value!r}")
    return value


def _fallback(section: Mapping[str, Any]) -> str:
    """allocator.infeasible_fallback (absent: "least_squares", docs/design.md §7)."""
    value = section.get("infeasible_fallback", "least_squares")
    if value not in INFEASIBLE_FALLBACKS:
        raise ControlConfigError(
            f"control config field 'allocator.infeasible_fallback': must be one of {', '.join(INFEASIBLE_FALLBACKS)}, "
            f"got {value!r}"
        )
    return str(value)


def _section(data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = data.get(key)
    if not isinstance(value, Mapping):
        raise ControlConfigError(
            f"control config field '{key}': is missing or not a mapping; copy it from the bundled control.yaml"
        )
    return value


def _number(
    section: Mapping[str, Any], path: str, key: str, low: float = 0.0, high: float = np.inf, include_low: bool = False
) -> float:
    value = section.get(key)
    number = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    ok = math.isfinite(number) and (number >= low if include_low else number > low) and number <= high
    if not ok:
        bound = f"{'>=' if include_low else '>'} {low}" + (f" and <= {high}" if np.isfinite(high) else "")
        raise ControlConfigError(f"control config field '{path}.{key}': must be a number {bound}, got {value!r}")
    return number


def _axis_vector(section: Mapping[str, Any], path: str, key: str, allow_zero: bool) -> np.ndarray:
    raw = section.get(key)
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        arr = np.full(1, np.nan)
    if arr.ndim == 0:
        arr = np.full(OUTPUT_DIM, float(arr))
    ok = (
        arr.shape == (OUTPUT_DIM,)
        and bool(np.all(np.isfinite(arr)))
        and bool(np.all(arr >= 0 if allow_zero else arr > 0))
    )
    if not ok:
        sign = "non-negative" if allow_zero else "positive"
        raise ControlConfigError(
            f"control config field '{path}.{key}': must be a {sign} number or a list of 6 {sign} numbers "
            f"(x, y, z, roll, pitch, yaw), got {raw!r}"
        )
    return arr


def _clf_gains(section: Mapping[str, Any], path: str, iss: bool) -> ClfQpGains:
    epsilon_bar = _number(section, path, "epsilon_bar") if iss else None
    if not iss and section.get("epsilon_bar") is not None:
        raise ControlConfigError(
            f"control config field '{path}.epsilon_bar': the nominal CLF-QP has no ISS term; remove it"
        )
    return ClfQpGains(
        epsilon=_number(section, path, "epsilon", high=1.0),
        epsilon_bar=epsilon_bar,
        regularization=_number(section, path, "regularization"),
        slack_weight=_number(section, path, "slack_weight"),
    )


def control_config_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> ControlConfig:
    """Validate a parsed control configuration (fields as in config/control.yaml)."""
    if not isinstance(data, Mapping):
        raise ControlConfigError(
            "control config: the file must contain a mapping of sections (clf, res_iss_clf_qp, ...)"
        )
    clf = _section(data, "clf")
    pid = _section(data, "pid")
    qp = _section(data, "qp")
    alloc = _section(data, "allocator")
    max_iter = qp.get("max_iter")
    if not isinstance(max_iter, int) or isinstance(max_iter, bool) or max_iter < 1:
        raise ControlConfigError(f"control config field 'qp.max_iter': must be a positive integer, got {max_iter!r}")
    qp_settings = QPSettings(
        eps_abs=_number(qp, "qp", "eps_abs"), eps_rel=_number(qp, "qp", "eps_rel", include_low=True), max_iter=max_iter
    )
    return ControlConfig(
        care_q=_number(clf, "clf", "q"),
        care_r=_number(clf, "clf", "r"),
        res_iss_clf_qp=_clf_gains(_section(data, "res_iss_clf_qp"), "res_iss_clf_qp", iss=True),
        clf_qp=_clf_gains(_section(data, "clf_qp"), "clf_qp", iss=False),
        pid=PidGains(
            kp=_axis_vector(pid, "pid", "kp", False),
            ki=_axis_vector(pid, "pid", "ki", True),
            kd=_axis_vector(pid, "pid", "kd", False),
            integral_limit=_axis_vector(pid, "pid", "integral_limit", False),
        ),
        lyapunov_epsilon=_number(pid, "pid", "lyapunov_epsilon", high=1.0),
        qp=qp_settings,
        allocator=AllocatorSettings(
            wrench_tolerance=_number(alloc, "allocator", "wrench_tolerance"),
            least_squares_regularization=_number(alloc, "allocator", "least_squares_regularization"),
            qp=replace(qp_settings, polish=False),  # deterministic without it (cdpr_model.qp); tensions are clipped
            infeasible_fallback=_fallback(alloc),
        ),
        source=source,
        observer_bandwidth=(
            _number(data["res_iss_clf_qp_do"], "res_iss_clf_qp_do", "observer_bandwidth")
            if isinstance(data.get("res_iss_clf_qp_do"), Mapping)
            else 20.0
        ),
        pid_feedback_saturation=_flag(pid, "pid", "feedback_saturation", False),
    )


def bundled_control_config() -> Path:
    """Path of the bundled cdpr_control/config/control.yaml."""
    return Path(str(resources.files("cdpr_control") / "config" / "control.yaml"))


def load_control_config(path: str | Path | None = None) -> ControlConfig:
    """Load and validate control.yaml; None or '' loads the bundled file."""
    path = bundled_control_config() if path in (None, "") else Path(path)
    try:
        data = read_yaml(path, "control config")
    except DescriptionError as exc:
        raise ControlConfigError(str(exc)) from None
    return control_config_from_dict(data, source=str(path))


# ---------------------------------------------------------------------------------------------
# controller inputs, output and helpers
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlInputs:
    """What a controller sees at one tick (built by :func:`control_inputs`).

    time t [s]; state x (12,) measured; lower, upper (m,) [N] tension bounds the tensions must keep;
    reference y_d (6,) [m, rad], yd_dot (6,) [m/s, rad/s], yd_ddot (6,) [m/s^2, rad/s^2] at t;
    W (6, m) straight-cable wrench matrix at the measured pose; output dynamics (12) at x:
    F_p (6,), G_p (6, m) with y_ddot = F_p + G_p u, y_dot (6,) = [v; T omega]."""

    time: float
    state: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    y_d: np.ndarray
    yd_dot: np.ndarray
    yd_ddot: np.ndarray
    W: np.ndarray
    F_p: np.ndarray
    G_p: np.ndarray
    y_dot: np.ndarray


def control_inputs(
    description: RobotDescription,
    t: float,
    state: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    reference: tuple[np.ndarray, np.ndarray, np.ndarray],
    geometry: StraightGeometry | None = None,
) -> ControlInputs:
    """ControlInputs at time t [s] and the measured state (12,): W of the straight cables at its pose
    (geometry: that model when the caller has it, e.g. shared with the detector and the manager), the
    output dynamics (12) with that W, the bounds (m,) [N] and reference = (y_d, yd_dot, yd_ddot)."""
    geometry = straight_geometry(description, state) if geometry is None else geometry
    W = geometry.wrench_matrix
    F_p, G_p, y_dot = output_dynamics(description, state, W, geometry.rotation)
    y_d, yd_dot, yd_ddot = reference
    return ControlInputs(t, state, lower, upper, y_d, yd_dot, yd_ddot, W, F_p, G_p, y_dot)


@dataclass(frozen=True)
class ControlOutput:
    """One control tick (fields of cdpr_msgs/ControllerStatus).

    tensions_proposal (m,) [N] (empty for PID); wrench (6,) commanded W u (or the PID wrench)
    [N, N m]; lyapunov V_eps [-]; lyapunov_rate L_FV + L_GV b [1/s]; lyapunov_bound
    -(c3/eps) V_eps - (1/eps_bar)||L_GV||^2 [1/s]; slack delta [1/s]; error eta (12,);
    qp_status QP_*; solve_time [s]; iterations; fallback: name of the fallback used ('' = none);
    feedback_scale: the PID-QP's feedback saturation s* in [0, 1] (1 = not saturated, NaN = no
    producible base, left to the allocator; always 1 for the CLF controllers).
    """

    tensions_proposal: np.ndarray
    wrench: np.ndarray
    lyapunov: float
    lyapunov_rate: float
    lyapunov_bound: float
    slack: float
    error: np.ndarray
    qp_status: int
    solve_time: float
    iterations: int
    fallback: str = ""
    feedback_scale: float = 1.0


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi) [rad]."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def output_error(state: np.ndarray, y_dot: np.ndarray, y_d: np.ndarray, yd_dot: np.ndarray) -> np.ndarray:
    """eta = [y - y_d; y_dot - yd_dot] (12,), orientation error wrapped to [-pi, pi).

    Written into one array (the operations of wrap_angle in place, the same values)."""
    eta = np.empty(12)
    np.subtract(state[:6], y_d, out=eta[:6])
    angle = eta[3:6]
    angle += np.pi
    np.remainder(angle, 2.0 * np.pi, out=angle)
    angle -= np.pi
    np.subtract(y_dot, yd_dot, out=eta[6:])
    return eta


def euler_rates(state: np.ndarray) -> np.ndarray:
    """y_dot = [v; T(theta) omega] (6,)."""
    return np.concatenate((linear_velocity(state), omega_to_euler_rate(orientation(state)) @ angular_velocity(state)))


def qp_status_code(solver_status: int, finite: bool) -> int:
    """cdpr_model.qp status -> ControllerStatus.QP_* (non-finite solution = infeasible)."""
    if solver_status == STATUS_SOLVED and finite:
        return QP_SOLVED
    return QP_MAX_ITER if solver_status == STATUS_MAX_ITER else QP_INFEASIBLE


class Controller(Protocol):
    name: str

    def compute(self, inputs: ControlInputs) -> ControlOutput: ...

    def reset(self) -> None: ...


# ---------------------------------------------------------------------------------------------
# CLF-QP controllers (17)/(18)
# ---------------------------------------------------------------------------------------------
class ClfQpController:
    """RES-ISS-CLF-QP (gains.epsilon_bar set) or nominal CLF-QP (epsilon_bar None).

    QP in z = (u, delta_s) with delta = delta_s / sqrt(p_delta) (a change of variable that keeps
    the Hessian well conditioned; the optimisation problem is unchanged), proxsuite through
    cdpr_model.qp.solve_box_qp:  H = 2 blockdiag(G_p^T G_p + lambda I, 1),
    g = [2 G_p^T (F_p - yd_ddot); 0], one inequality row [L_GV G_p, -1/sqrt(p_delta)] z <=
    -L_FV - L_GV (F_p - yd_ddot) - (c3/eps) V_eps - (1/eps_bar)||L_GV||^2 (row normalised), box
    [tau_min, 0] <= z <= [upper, inf]. When L_GV G_p = 0 (e.g. eta = 0) the row does not depend
    on u: the QP is solved in u alone and delta = max(0, LHS) (the same optimum, without the
    degenerate row).

    Fallback when the QP is not solved (status, non-finite x): (1) bounded least squares of the
    RES-LQR nominal acceleration a = yd_ddot - L_GV^T/(2 eps) without the CLF row
    (min ||G_p u + F_p - a||^2 + lambda ||u||^2 in the box); (2) if that fails too, the previous
    tensions clipped to the current bounds, or before any tick the min-norm gravity-holding
    tensions clipped to the bounds. qp_status keeps the failing status (QP_MAX_ITER /
    QP_INFEASIBLE), ControlOutput.fallback names the fallback and slack reports the relaxation
    the fallback tensions need (max(0, LHS)), so that rate <= bound + slack always holds.
    """

    def __init__(
        self,
        name: str,
        description: RobotDescription,
        gains: ClfQpGains,
        care_q: float = 25.0,
        care_r: float = 1.0,
        qp_settings: QPSettings = QPSettings(),
    ) -> None:
        self.name = name
        self.description = description
        self.gains = gains
        self.clf = ResClf(gains.epsilon, care_q, care_r)
        self.qp_settings = qp_settings
        self._iss_gain = 0.0 if gains.epsilon_bar is None else 1.0 / gains.epsilon_bar
        self._slack_scale = 1.0 / np.sqrt(gains.slack_weight)
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def constraint_terms(self, eta: np.ndarray) -> tuple[float, float, np.ndarray, float]:
        """(V_eps, L_FV, L_GV, decay) with decay = (c3/eps) V_eps + (1/eps_bar)||L_GV||^2, the
        terms of the CLF row: L_FV + L_GV b + decay <= delta."""
        terms = self.clf.terms(eta)
        decay = self.clf.decay_rate * terms.value + self._iss_gain * float(terms.lg @ terms.lg)
        return terms.value, terms.lf, terms.lg, decay

    def compute(self, inputs: ControlInputs) -> ControlOutput:
        lower, upper, W, G_p = inputs.lower, inputs.upper, inputs.W, inputs.G_p
        m = G_p.shape[1]
        eta = output_error(inputs.state, inputs.y_dot, inputs.y_d, inputs.yd_dot)
        value, lf, lg, decay = self.constraint_terms(eta)
        drift = inputs.F_p - inputs.yd_ddot
        row_u = lg @ G_p  # d(L_GV b)/du
        rhs = -lf - float(lg @ drift) - decay  # CLF row: row_u u - delta <= rhs
        # H = 2 blockdiag(G_p^T G_p + lambda I, 1), g = [2 G_p^T drift; 0] of the QP in z = (u, delta_s),
        # written in place into the (m + 1)-sized arrays (u's block is hessian[:m, :m], gradient[:m])
        hessian = np.zeros((m + 1, m + 1))
        hessian_u = hessian[:m, :m]
        np.matmul(G_p.T, G_p, out=hessian_u)
        hessian.flat[: m * (m + 2) : m + 2] += self.gains.regularization  # u's diagonal
        hessian *= 2.0
        hessian[m, m] = 2.0
        gradient = np.zeros(m + 1)
        np.matmul(G_p.T, drift, out=gradient[:m])
        gradient *= 2.0
        row_norm = math.sqrt(float(row_u @ row_u))
        if row_norm > _ROW_NORM_MIN:
            result, u, slack_scaled = self._solve_with_row(hessian, gradient, row_u, rhs, lower, upper)
        else:
            # L_GV G_p = 0: the CLF row does not depend on u, delta = max(0, -rhs) is optimal and the
            # (degenerate) row is left out.
            result = solve_box_qp(
                np.ascontiguousarray(hessian_u), gradient[:m].copy(), lower, upper, settings=self.qp_settings
            )
            u, slack_scaled = result.x, None
        status = qp_status_code(result.status, bool(np.isfinite(result.x).all()))
        solve_time, iterations, fallback = result.solve_time, result.iterations, ""
        if status == QP_SOLVED:
            u = np.minimum(np.maximum(u, lower), upper)  # np.clip's values without its wrapper
        else:
            u, extra_time, extra_iter, fallback = self._fallback(eta, W, G_p, drift, lower, upper)
            solve_time, iterations = solve_time + extra_time, iterations + extra_iter
        rate = lf + float(lg @ (drift + G_p @ u))
        if status == QP_SOLVED and slack_scaled is not None:
            slack = max(slack_scaled * self._slack_scale, 0.0)
        else:  # the relaxation these tensions actually need (row left out, or fallback tensions)
            slack = max(rate + decay, 0.0)
        self._previous = u
        return ControlOutput(u, W @ u, value, rate, -decay, slack, eta, status, solve_time, iterations, fallback)

    def _solve_with_row(
        self,
        hessian: np.ndarray,
        gradient: np.ndarray,
        row_u: np.ndarray,
        rhs: float,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> tuple[QPResult, np.ndarray, float]:
        """The QP in z = (u, delta_s) with H (m + 1, m + 1) and g (m + 1,) of compute: returns
        (QPResult, u, delta_s)."""
        m = row_u.size
        row = np.empty((1, m + 1))
        row[0, :m] = row_u
        row[0, m] = -self._slack_scale
        norm = math.sqrt(float(row[0] @ row[0]))
        row /= norm
        box_low = np.empty(m + 1)
        box_low[:m] = lower
        box_low[m] = 0.0
        box_up = np.empty(m + 1)
        box_up[:m] = upper
        box_up[m] = np.inf
        result = solve_box_qp(
            hessian,
            gradient,
            box_low,
            box_up,
            in_matrix=row,
            in_lower=_MINUS_INF,
            in_upper=np.array([rhs / norm]),
            settings=self.qp_settings,
        )
        return result, result.x[:m], float(result.x[m])

    def _fallback(
        self, eta: np.ndarray, W: np.ndarray, G_p: np.ndarray, drift: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray, float, int, str]:
        m = G_p.shape[1]
        target = self.clf.nominal_feedback(eta) - drift  # G_p u = a - F_p
        result = solve_box_qp(
            2.0 * (G_p.T @ G_p + self.gains.regularization * np.eye(m)),
            -2.0 * (G_p.T @ target),
            lower,
            upper,
            settings=self.qp_settings,
        )
        if result.solved:
            return np.clip(result.x, lower, upper), result.solve_time, result.iterations, "nominal_least_squares"
        if self._previous is not None:
            return np.clip(self._previous, lower, upper), result.solve_time, result.iterations, "previous_tensions"
        hold = np.linalg.pinv(W) @ (-self.description.gravity_wrench)
        return np.clip(hold, lower, upper), result.solve_time, result.iterations, "gravity_hold"


# ---------------------------------------------------------------------------------------------
# PID-QP baseline
# ---------------------------------------------------------------------------------------------
def inverse_output_dynamics(
    description: RobotDescription, state: np.ndarray, acceleration: np.ndarray, F_p: np.ndarray
) -> np.ndarray:
    """Wrench w (6,) [N, N m] that gives the output acceleration `acceleration` (6,) under (12).

    With G_p u = D W u, D = blockdiag(I3/m, T I_w^-1): w = D^-1 (a - F_p), i.e.
    force  F = m (a_p + g e_z)                          (F_p,p = -g e_z),
    torque tau = I_w E (a_theta - T_dot omega) + omega x I_w omega
               = I_w omega_dot + omega x I_w omega with omega_dot = E theta_ddot + E_dot theta_dot
    (E T = I and E_dot theta_dot = -E T_dot omega).
    """
    theta = orientation(state)
    inertia_w = world_inertia(description.inertia, rotation_zyx(theta))
    force = description.mass * (acceleration[:3] - F_p[:3])
    torque = inertia_w @ (euler_rate_to_omega(theta) @ (acceleration[3:] - F_p[3:]))
    return np.concatenate((force, torque))


def output_acceleration(
    description: RobotDescription, state: np.ndarray, wrench: np.ndarray, F_p: np.ndarray
) -> np.ndarray:
    """Output acceleration y_ddot (6,) [m/s^2, rad/s^2] of the cable wrench `wrench` (6,) [N, N m]
    under (12): F_p + D w with D = blockdiag(I3/m, T I_w^-1) (G_p = D W), the inverse of
    inverse_output_dynamics."""
    theta = orientation(state)
    inertia_w = world_inertia(description.inertia, rotation_zyx(theta))
    linear = F_p[:3] + wrench[:3] / description.mass
    angular = F_p[3:] + omega_to_euler_rate(theta) @ np.linalg.solve(inertia_w, wrench[3:])
    return np.concatenate((linear, angular))


# ControlOutput.fallback of a saturated PID tick, by the base kept (PidController)
SATURATION_FALLBACKS = ("feedback_scaled", "gravity_hold_scaled")

DEFAULT_CONTROL_PERIOD = 0.02  # s, the bundled scenarios' control period (50 Hz): make_controller's default
MAX_INTEGRAL_STEP = 2 * DEFAULT_CONTROL_PERIOD  # s, PidController's default longest integration step


def integrate_conditionally(integral: np.ndarray, error: np.ndarray, dt: float, gains: PidGains) -> np.ndarray:
    """The PID integral (6,) [m s, rad s] one step dt [s] on: z + c e dt clipped to +-integral_limit,
    c_i = 1 where Kp_i |e_i| <= Ki_i integral_limit_i, else 0 (conditional integration; see
    PidController). Where every c_i = 1 the result is the plain clamped sum, bit for bit."""
    limit = gains.integral_limit
    step = error * dt
    outside = gains.kp * np.abs(error) > gains.ki * limit
    if outside.any():
        step = np.where(outside, 0.0, step)
    clipped: np.ndarray = np.minimum(np.maximum(integral + step, -limit), limit)
    return clipped


def allocatable(
    wrench_matrix: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray, settings: AllocatorSettings
) -> bool:
    """Does the allocator (1) produce `wrench` (6,) [N, N m] exactly with W = `wrench_matrix` (6, m)
    inside [lower, upper] (m,) [N]? Its own first stage with its settings (the minimum-norm QP,
    ||W tau - w|| <= wrench_tolerance; cdpr_model.distribution.distribute_tensions without
    fallback), so the verdict is the allocator's, bit for bit (docs/design.md §7)."""
    return distribute_tensions(
        wrench_matrix,
        wrench,
        lower,
        upper,
        tolerance=settings.wrench_tolerance,
        settings=settings.qp,
        fallback=False,
    ).feasible


class SaturatedWrench(NamedTuple):
    """wrench (6,) [N, N m] to command; scale s* in [0, 1] of the part beyond the base (1: the
    wrench as computed; NaN: no base producible, the wrench as computed, left to the allocator's
    fallback); base: index in `bases` of the base kept (-1: none, the wrench as computed)."""

    wrench: np.ndarray
    scale: float
    base: int


def saturate_feedback(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    bases: Sequence[np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    settings: AllocatorSettings,
) -> SaturatedWrench:
    """A wrench saturated within the set the allocator can produce (docs/design.md §6 "PID-QP").

    For the first base w_b (6,) [N, N m] of `bases` that the cables can hold, with dw = w - w_b
    (w = `wrench` (6,) [N, N m]) the command is w_b + s dw, s the largest scale the allocator's
    (1) produces exactly,

        s* = max s  s.t.  W tau = w_b + s dw,  lower <= tau <= upper,  0 <= s <= 1

    (W = `wrench_matrix` (6, m), bounds (m,) [N]), backed off to s* - 1e-6 where (1) is exact:
    the LP of the allocator's scaled fallback (docs/design.md §7),
    cdpr_model.distribution.largest_producible_scale with the allocator's `settings`. The
    producible wrenches form a convex set, so w_b + s dw is producible for every s in [0, s*]: the
    command keeps the direction of dw from w_b and is the largest such wrench the cables can
    produce. When w is allocatable (`allocatable`: the allocator's own verdict) it is returned
    unchanged, the same array, with s = 1 and base -1; when no base is producible, w unchanged
    with s = NaN (the allocator's fallback then applies)."""
    if allocatable(wrench_matrix, wrench, lower, upper, settings):
        return SaturatedWrench(wrench, 1.0, -1)
    for index, base in enumerate(bases):
        delta = wrench - base
        found = largest_producible_scale(
            wrench_matrix,
            base,
            delta,
            lower,
            upper,
            regularization=settings.least_squares_regularization,
            tolerance=settings.wrench_tolerance,
            settings=settings.qp,
        )
        if found is not None:
            return SaturatedWrench(base + found.scale * delta, found.scale, index)
    return SaturatedWrench(wrench, math.nan, -1)


def pid_saturation(config: ControlConfig) -> AllocatorSettings | None:
    """PidController's `saturation` for `config`: its allocator settings when control.yaml
    `pid.feedback_saturation` is true, else None (the default: the unsaturated PID of the paper's
    baseline, its wrench as computed)."""
    return config.allocator if config.pid_feedback_saturation else None


class PidController:
    """PID-QP: Cartesian PID on y with acceleration feed-forward and inverse output dynamics; its
    wrench is distributed by the allocator's QP (1), and optionally its feedback is saturated
    within the wrench set (1) can produce.

    a = yd_ddot + a_fb, a_fb = -Kd e_dot - Kp e - Ki z, wrench w = inverse_output_dynamics(a) =
    D^-1 (a - F_p), with the integral z (6,) [m s, rad s] advanced per axis i by conditional
    integration (anti-windup, docs/design.md §6 "PID anti-windup"):

        z_i <- clip(z_i + c_i e_i dt, -z_max_i, z_max_i),   c_i = 1 if Kp_i |e_i| <= Ki_i z_max_i else 0

    dt = min(max(t - t_previous, 0), max_step) [s] (the first call: 0) and z_max = integral_limit.
    An axis integrates only while its proportional action is within the integral's whole authority
    Ki z_max (10 m/s^2 with the bundled gains: |e| <= 33 mm, 33 mrad): a larger error (a stall, a
    reference that jumped ahead, a command the cables cannot produce) is the P and D terms' to
    remove, and integrating it would only fill z up to its clamp, from where it must be integrated
    back through an overshoot. max_step [s] (two control periods: make_controller passes 2 x the
    scenario's period, 0.04 s at 50 Hz) bounds the step after a gap in the ticks: the error of the
    time nobody ticked was not observed.

    Feedback saturation (`saturation` = the allocator's settings; None, the default of control.yaml
    `pid.feedback_saturation: false` and of the paper's baseline: off, the wrench as computed):
    when the allocator cannot produce w exactly (`allocatable`: its own stage (1)), the integral is
    not advanced on this tick (z keeps its previous value: the anti-windup
    sees the saturation) and the wrench with that z is saturated by `saturate_feedback` with the
    base w_ff = inverse_output_dynamics(yd_ddot) (gravity, inertia and Coriolis compensation and
    the feed-forward, no feedback): w = w_ff + s* D^-1 a_fb, the output acceleration
    yd_ddot + s* a_fb, i.e. the feedback scaled into the producible set, its direction kept
    (fallback "feedback_scaled"). When the cables cannot produce w_ff either (fast rotation: its
    Coriolis terms), the base is the static hold -w_g (as the allocator's scaled fallback,
    fallback "gravity_hold_scaled"); when neither is producible, w as computed (feedback_scale
    NaN, fallback "feedback_unsaturated", the allocator's fallback applies). The allocator then
    distributes a producible wrench instead of falling back to its least squares, which trades
    torques for forces. When w is allocatable nothing changes (the same arrays; s = 1), so the
    closed loops that never ask for an infeasible wrench are bit-identical with and without it.

    In the normal closed loops none of these bounds is reached with the PID's own gains (the tick
    period is 0.02 or 0.01 s, |e| stays below 1 mm and every wrench is allocatable); with Ki = 0
    (pid_matched) no axis integrates, which changes nothing as Ki z is 0 either way. No controller
    QP of its own: tensions come from the allocator (tensions_proposal empty, qp_status
    QP_NOT_RUN; the saturation's QPs are the allocator's (1) and its LP, their time is not
    reported); feedback_scale is s* (1 when not saturated). For comparison in the logs,
    lyapunov / lyapunov_rate are V_eps and L_FV + L_GV b of the RES-CLF with eps =
    lyapunov_epsilon for the commanded acceleration, and lyapunov_bound = -(c3/eps) V_eps (slack 0).
    """

    def __init__(
        self,
        description: RobotDescription,
        gains: PidGains,
        lyapunov: ResClf,
        max_step: float = MAX_INTEGRAL_STEP,
        saturation: AllocatorSettings | None = None,
    ) -> None:
        self.name = "pid"
        self.description = description
        self.gains = gains
        self.clf = lyapunov
        self.max_step = float(max_step)
        self.saturation = saturation
        self._hold = hold_wrench(description.gravity_wrench)  # -w_g, the second base of the saturation
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(OUTPUT_DIM)
        self._last_time: float | None = None

    def compute(self, inputs: ControlInputs) -> ControlOutput:
        t, state, yd_ddot = inputs.time, inputs.state, inputs.yd_ddot
        eta = output_error(state, inputs.y_dot, inputs.y_d, inputs.yd_dot)
        error, error_rate = eta[:OUTPUT_DIM], eta[OUTPUT_DIM:]
        dt = 0.0 if self._last_time is None else min(max(t - self._last_time, 0.0), self.max_step)
        self._last_time = t
        g = self.gains
        integral = integrate_conditionally(self.integral, error, dt, g)
        acceleration = yd_ddot - g.kd * error_rate - g.kp * error - g.ki * integral
        wrench = inverse_output_dynamics(self.description, state, acceleration, inputs.F_p)
        scale, fallback = 1.0, ""
        settings = self.saturation
        if settings is not None and not allocatable(inputs.W, wrench, inputs.lower, inputs.upper, settings):
            integral = self.integral  # not advanced while saturated (anti-windup)
            acceleration = yd_ddot - g.kd * error_rate - g.kp * error - g.ki * integral
            wrench = inverse_output_dynamics(self.description, state, acceleration, inputs.F_p)
            bases = (inverse_output_dynamics(self.description, state, yd_ddot, inputs.F_p), self._hold)
            wrench, scale, base = saturate_feedback(inputs.W, wrench, bases, inputs.lower, inputs.upper, settings)
            if base >= 0:
                acceleration = output_acceleration(self.description, state, wrench, inputs.F_p)
                fallback = SATURATION_FALLBACKS[base]
            elif math.isnan(scale):
                fallback = "feedback_unsaturated"
        self.integral = integral
        terms = self.clf.terms(eta)
        rate = terms.lf + float(terms.lg @ (acceleration - yd_ddot))
        return ControlOutput(
            np.zeros(0),
            wrench,
            terms.value,
            rate,
            -self.clf.decay_rate * terms.value,
            0.0,
            eta,
            QP_NOT_RUN,
            0.0,
            0,
            fallback,
            scale,
        )


# ---------------------------------------------------------------------------------------------
# the controller registry: name -> factory(description, config). The one list of controllers:
# the controller node's parameter, `cdpr run --controller` and the benchmarks read it. A new
# controller adds its class (and its config section) and one entry here.
# ---------------------------------------------------------------------------------------------
ControllerFactory = Callable[[RobotDescription, ControlConfig, float], Controller]  # (.., control period [s])

CONTROLLERS: dict[str, ControllerFactory] = {
    "res_iss_clf_qp": lambda d, c, _p: ClfQpController("res_iss_clf_qp", d, c.res_iss_clf_qp, c.care_q, c.care_r, c.qp),
    "clf_qp": lambda d, c, _p: ClfQpController("clf_qp", d, c.clf_qp, c.care_q, c.care_r, c.qp),
    "pid": lambda d, c, p: PidController(
        d, c.pid, ResClf(c.lyapunov_epsilon, c.care_q, c.care_r), max_step=2 * p, saturation=pid_saturation(c)
    ),
}


def _variant(name: str) -> ControllerFactory:
    """Factory of a controller of cdpr_control.variants (imported on use: variants builds on this module)."""

    def factory(description: RobotDescription, config: ControlConfig, control_period: float) -> Controller:
        from .variants import VARIANT_FACTORIES

        return VARIANT_FACTORIES[name](description, config, control_period)

    return factory


# matched baselines and the disturbance-observer variant (issue 12, cdpr_control.variants)
CONTROLLERS.update({name: _variant(name) for name in ("pid_matched", "clf_qp_matched", "res_iss_clf_qp_do")})
CONTROLLER_NAMES = tuple(CONTROLLERS)  # registration order; the first is the default


def make_controller(
    name: str, description: RobotDescription, config: ControlConfig, control_period: float = DEFAULT_CONTROL_PERIOD
) -> Controller:
    """Controller `name` of the registry CONTROLLERS (ControlConfigError for an unknown name) for
    ticks every `control_period` [s] (Scenario.control_period; the PID's longest integration step
    is two of them)."""
    factory = CONTROLLERS.get(name)
    if factory is None:
        raise ControlConfigError(f"controller '{name}': must be one of {', '.join(CONTROLLERS)}")
    if not (math.isfinite(control_period) and control_period > 0.0):
        raise ControlConfigError(f"control_period: must be a positive number of seconds, got {control_period!r}")
    return factory(description, config, control_period)


# ---------------------------------------------------------------------------------------------
# the control tick shared by the nodes and in-process loops
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerStep:
    """Reference (y_d, yd_dot, yd_ddot) at t, the straight-cable W at the measured pose, output."""

    time: float
    y_d: np.ndarray
    yd_dot: np.ndarray
    yd_ddot: np.ndarray
    wrench_matrix: np.ndarray
    output: ControlOutput


@dataclass(frozen=True)
class TickResult:
    """A full control tick: controller step and tension allocation."""

    step: ControllerStep
    allocation: AllocationResult

    @property
    def tensions(self) -> np.ndarray:
        return self.allocation.tensions


def controller_step(
    controller: Controller,
    description: RobotDescription,
    trajectory: ReferencePath,
    t: float,
    state: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    geometry: StraightGeometry | None = None,
) -> ControllerStep:
    """Reference at t [s], model terms (W, F_p, G_p, y_dot) at the measured state, controller
    (geometry: the straight-cable model at the pose of `state` when the caller has it)."""
    inputs = control_inputs(description, t, state, lower, upper, trajectory.sample(t), geometry)
    output = controller.compute(inputs)
    return ControllerStep(t, inputs.y_d, inputs.yd_dot, inputs.yd_ddot, inputs.W, output)


def control_tick(
    controller: Controller,
    allocator: TensionAllocator,
    description: RobotDescription,
    trajectory: Trajectory,
    t: float,
    state: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    geometry: StraightGeometry | None = None,
) -> TickResult:
    """controller_step then the allocator (1) on its wrench with the same W and bounds."""
    step = controller_step(controller, description, trajectory, t, state, lower, upper, geometry)
    allocation = allocator.allocate(step.wrench_matrix, step.output.wrench, lower, upper)
    return TickResult(step, allocation)


__all__ = [
    "CONTROLLERS",
    "CONTROLLER_NAMES",
    "MAX_INTEGRAL_STEP",
    "SATURATION_FALLBACKS",
    "ClfQpController",
    "ClfQpGains",
    "ControlConfig",
    "ControlConfigError",
    "ControlInputs",
    "ControlOutput",
    "ControllerStep",
    "PidController",
    "PidGains",
    "SaturatedWrench",
    "TickResult",
    "allocatable",
    "control_config_from_dict",
    "control_inputs",
    "control_tick",
    "controller_step",
    "integrate_conditionally",
    "inverse_output_dynamics",
    "load_control_config",
    "make_controller",
    "output_acceleration",
    "output_error",
    "pid_saturation",
    "saturate_feedback",
]
