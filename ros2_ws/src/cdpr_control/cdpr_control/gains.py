"""Effective closed-loop gains of the controllers per output axis, analytic and numerical.

Every controller closes the output chain eta_dot = F eta + G b (cdpr_control.clf) with an output
acceleration error b = F_p + G_p u - yd_ddot. Linearised at rest, each axis becomes
    e_ddot = -k e - d e_dot - k_i int(e)      (stiffness k [1/s^2], damping d [1/s], integral k_i [1/s^3]),
natural frequency w_n = sqrt(k) [rad/s] and damping ratio zeta = d / (2 sqrt(k)) of the PD part.

CLF controllers (RES-ISS-CLF-QP (17)/(18) and the nominal CLF-QP). The cost ||G_p u + F_p -
yd_ddot||^2 = ||b||^2 (plus lambda ||u||^2, a bias of ~3e-3 m/s^2) is minimal at b = 0; when the
CLF row  L_FV + L_GV b + decay <= 0,  decay = (c3/eps) V_eps + (1/eps_bar) ||L_GV||^2,  is active
the min-norm solution is  b = -(L_FV + decay) L_GV^T / ||L_GV||^2.  Per axis, with the CARE
solution block P = [[p11, p12], [p12, p22]] and P_eps = [[p11/eps^2, p12/eps], [p12/eps, p22]]:
    V_eps = p11/eps^2 e^2 + 2 p12/eps e e_dot + p22 e_dot^2,
    L_FV  = 2 p11/eps^2 e e_dot + 2 p12/eps e_dot^2,     L_GV = 2 (p12/eps e + p22 e_dot).
Position error at rest (e_dot = 0): L_FV = 0, the row is active (decay > 0) and
    b = -[c3 p11 / (2 p12 eps^2) + 2 p12 / (eps eps_bar)] e           -> stiffness k,
velocity error at e = 0: L_FV = 2 p12/eps e_dot^2 > 0, active, and
    b = -[p12 / (eps p22) + c3 / (2 eps) + 2 p22 / eps_bar] e_dot       -> damping d,
no integral action (k_i = 0); without the ISS term (eps_bar = None) the 1/eps_bar terms vanish.
For q = 25, r = 1, eps = 0.5, eps_bar = 1.7: k = 9.67 + 11.76 = 21.4 1/s^2, d = 1.69 + 0.82 + 6.96
= 9.47 1/s (w_n = 4.63 rad/s, zeta = 1.02); the nominal CLF-QP (eps = 1): k = 2.42, d = 1.25.
The min-norm law is positively homogeneous of degree one, not linear: k and d are its directional
derivatives along e and e_dot (exact along those directions, for any error size while the row is
active); for a mixed error the response is not k e + d e_dot.

PID (controllers.PidController): k = kp, d = kd, k_i = ki (inverse output dynamics, exact).

Numerical linearisation (:func:`numerical_gains`): the controller's own tick (controller_step +
allocator, cdpr_control.controllers.control_tick) at rest on the reference start pose, central
finite differences of b along each axis' position error and velocity error; for the integral gain
a second tick dt later with the same error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.kinematics import euler_rate_to_omega

from .allocator import TensionAllocator
from .clf import OUTPUT_DIM, ResClf
from .controllers import ClfQpGains, ControlConfig, Controller, PidGains, control_inputs
from .trajectory import Trajectory

AXIS_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class EffectiveGains:
    """Linearised closed-loop gains per output axis (6,) each: stiffness [1/s^2], damping [1/s],
    integral [1/s^3]."""

    stiffness: np.ndarray
    damping: np.ndarray
    integral: np.ndarray

    @property
    def natural_frequency(self) -> np.ndarray:
        """w_n = sqrt(k) [rad/s] (6,)."""
        natural_frequency: np.ndarray = np.sqrt(self.stiffness)
        return natural_frequency

    @property
    def damping_ratio(self) -> np.ndarray:
        """zeta = d / (2 sqrt(k)) [-] (6,)."""
        damping_ratio: np.ndarray = self.damping / (2.0 * np.sqrt(self.stiffness))
        return damping_ratio

    def as_dict(self) -> dict[str, list[float]]:
        return {
            "stiffness": self.stiffness.tolist(),
            "damping": self.damping.tolist(),
            "integral": self.integral.tolist(),
            "natural_frequency": self.natural_frequency.tolist(),
            "damping_ratio": self.damping_ratio.tolist(),
        }


def care_blocks(clf: ResClf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-axis CARE blocks (p11, p12, p22), each (6,), of the 12 x 12 P."""
    idx = np.arange(OUTPUT_DIM)
    return clf.p[idx, idx], clf.p[idx, OUTPUT_DIM + idx], clf.p[OUTPUT_DIM + idx, OUTPUT_DIM + idx]


def clf_effective_gains(clf: ResClf, epsilon_bar: float | None) -> EffectiveGains:
    """Analytic min-norm gains of a CLF-QP with the CLF row active (module docstring).

    k = c3 p11 / (2 p12 eps^2) + 2 p12 / (eps eps_bar),  d = p12 / (eps p22) + c3 / (2 eps) + 2 p22 / eps_bar.
    """
    p11, p12, p22 = care_blocks(clf)
    eps, c3 = clf.epsilon, clf.c3
    iss = 0.0 if epsilon_bar is None else 1.0 / epsilon_bar
    stiffness = c3 * p11 / (2.0 * p12 * eps**2) + 2.0 * p12 * iss / eps
    damping = p12 / (eps * p22) + c3 / (2.0 * eps) + 2.0 * p22 * iss
    return EffectiveGains(stiffness, damping, np.zeros(OUTPUT_DIM))


def clf_gains_for(gains: ClfQpGains, care_q: float, care_r: float) -> EffectiveGains:
    """Analytic gains of a ClfQpController configured with `gains` and CARE weights (q, r)."""
    return clf_effective_gains(ResClf(gains.epsilon, care_q, care_r), gains.epsilon_bar)


def pid_effective_gains(gains: PidGains) -> EffectiveGains:
    """PID with inverse output dynamics: k = kp, d = kd, k_i = ki per axis."""
    return EffectiveGains(
        np.asarray(gains.kp, float).copy(), np.asarray(gains.kd, float).copy(), np.asarray(gains.ki, float).copy()
    )


def analytic_gains(controller: Controller, config: ControlConfig) -> EffectiveGains:
    """Analytic gains of a controller object made by make_controller (CLF, PID or their variants)."""
    if hasattr(controller, "effective_gains"):
        gains: EffectiveGains = controller.effective_gains()
        return gains
    if hasattr(controller, "clf") and hasattr(controller, "gains") and isinstance(controller.gains, ClfQpGains):
        return clf_effective_gains(controller.clf, controller.gains.epsilon_bar)
    pid_gains = getattr(controller, "gains", None)
    if isinstance(pid_gains, PidGains):
        return pid_effective_gains(pid_gains)
    raise TypeError(f"no analytic gains for controller {getattr(controller, 'name', controller)!r}")


def _rest_state(y_d: np.ndarray) -> np.ndarray:
    state = np.zeros(2 * OUTPUT_DIM)
    state[:OUTPUT_DIM] = y_d
    return state


def _output_acceleration_error(
    controller: Controller,
    allocator: TensionAllocator,
    description: RobotDescription,
    reference: tuple[np.ndarray, np.ndarray, np.ndarray],
    t: float,
    state: np.ndarray,
) -> np.ndarray:
    """b = F_p + G_p u - yd_ddot (6,) of one tick (controller.compute + allocator) at `state`, time t
    [s] and a fixed reference (y_d, yd_dot, yd_ddot); W, F_p, G_p as in controllers.controller_step."""
    lower, upper = description.tension_min, description.tension_max
    inputs = control_inputs(description, t, state, lower, upper, reference)
    out = controller.compute(inputs)
    tensions = allocator.allocate(inputs.W, out.wrench, lower, upper).tensions
    error: np.ndarray = inputs.F_p + inputs.G_p @ tensions - inputs.yd_ddot
    return error


def numerical_gains(
    controller: Controller,
    allocator: TensionAllocator,
    description: RobotDescription,
    trajectory: Trajectory,
    position_step: float = 1e-2,
    velocity_step: float = 1e-2,
    integral_dt: float = 0.02,
    t: float = 0.0,
) -> EffectiveGains:
    """Finite-difference gains of the controller's own tick at rest on the reference pose y_d(t).

    For each axis i: k_i = -(b_i(+h e_i) - b_i(-h e_i)) / (2 h) with a position error h [m, rad]
    (controller reset before each tick), d_i likewise with a velocity error (Euler rate) h
    [m/s, rad/s] (angular velocity omega = E(theta) theta_dot); k_I,i = -(b_i(t + dt) - b_i(t)) / (h dt)
    from a second tick dt [s] later with the same position error. Returns EffectiveGains.

    Step size: the regularisation lambda ||u||^2 biases b at zero error by |b_0| ~ 3.4e-3 m/s^2 (z
    axis, gravity); the CLF row is active (and fixes b_i exactly) only when k h > |b_0|, i.e.
    h > 1.4e-3 m for the nominal CLF-QP (k = 2.4). The default 1e-2 keeps the row active for
    every controller; the CLF law is homogeneous of degree one, so the step size does not bias k.
    """
    reference = trajectory.sample(t)
    rest = _rest_state(reference[0])
    omega_of_rate = euler_rate_to_omega(reference[0][3:6])
    stiffness, damping, integral = (np.zeros(OUTPUT_DIM) for _ in range(3))

    def b_at(state: np.ndarray, when: float = t, reset: bool = True) -> np.ndarray:
        if reset:
            controller.reset()
        return _output_acceleration_error(controller, allocator, description, reference, when, state)

    for i in range(OUTPUT_DIM):
        responses = []
        for sign in (1.0, -1.0):
            pos = rest.copy()
            pos[i] += sign * position_step
            vel = rest.copy()
            rate = np.zeros(OUTPUT_DIM)
            rate[i] = sign * velocity_step
            vel[6:9] = rate[:3]
            vel[9:12] = omega_of_rate @ rate[3:]
            responses.append((b_at(pos)[i], b_at(vel)[i]))
        stiffness[i] = -(responses[0][0] - responses[1][0]) / (2.0 * position_step)
        damping[i] = -(responses[0][1] - responses[1][1]) / (2.0 * velocity_step)
        pos = rest.copy()
        pos[i] += position_step
        first = b_at(pos)[i]
        second = b_at(pos, t + integral_dt, reset=False)[i]
        integral[i] = -(second - first) / (position_step * integral_dt)
    controller.reset()
    return EffectiveGains(stiffness, damping, integral)


def format_gains_table(name: str, gains: EffectiveGains, numerical: EffectiveGains | None = None) -> str:
    """Plain-text table: one row per axis (k, d, k_i, w_n, zeta; numerical k, d, k_i if given)."""
    header = f"{name}\n  axis   k[1/s^2]   d[1/s]   ki[1/s^3]  wn[rad/s]   zeta"
    if numerical is not None:
        header += "   | num k     num d    num ki"
    lines = [header]
    for i, axis in enumerate(AXIS_NAMES):
        row = (
            f"  {axis:<5} {gains.stiffness[i]:10.4g} {gains.damping[i]:8.4g} {gains.integral[i]:10.4g} "
            f"{gains.natural_frequency[i]:10.4g} {gains.damping_ratio[i]:6.3f}"
        )
        if numerical is not None:
            row += f"   | {numerical.stiffness[i]:8.4g} {numerical.damping[i]:8.4g} {numerical.integral[i]:8.4g}"
        lines.append(row)
    return "\n".join(lines)


def relative_difference(a: np.ndarray, b: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """|a - b| / max(|a|, floor) elementwise."""
    relative: np.ndarray = np.abs(a - b) / np.maximum(np.abs(a), floor)
    return relative


__all__ = [
    "AXIS_NAMES",
    "EffectiveGains",
    "analytic_gains",
    "care_blocks",
    "clf_effective_gains",
    "clf_gains_for",
    "format_gains_table",
    "numerical_gains",
    "pid_effective_gains",
    "relative_difference",
]
