"""Controllers beyond the paper's three: matched baselines and RES-ISS-CLF-QP with a disturbance observer.

- ``pid_matched``: the PID of controllers.PidController with kp = k, kd = d of RES-ISS-CLF-QP's
  effective gains (cdpr_control.gains, same natural frequency and damping ratio per axis) and
  ki = 0 (a PD: integral action would add a third pole and change w_n, zeta). Derived at start-up
  from the configured eps, eps_bar, q, r, so changing eps moves it.
- ``clf_qp_matched``: the nominal CLF-QP (no ISS term) with CARE weight q' and RES parameter eps'
  chosen so that its min-norm gains have the same w_n and zeta: zeta of the nominal CLF-QP does
  not depend on eps (k ~ 1/eps^2, d ~ 1/eps), so q' solves zeta(q') = zeta (scipy brentq on
  log q', zeta decreasing in q') and then eps' = sqrt(k_1(q')) / w_n with k_1 the stiffness at eps = 1.
- ``res_iss_clf_qp_do``: :class:`DisturbanceObserverClfQp`.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.optimize import brentq

from cdpr_model.description import RobotDescription

from .clf import OUTPUT_DIM, ResClf
from .controllers import (
    ClfQpController, ClfQpGains, ControlConfig, ControlConfigError, ControlOutput, PidController, PidGains,
    euler_rates,
)
from .gains import EffectiveGains, clf_effective_gains

DEFAULT_OBSERVER_BANDWIDTH = 20.0  # rad/s, used when control.yaml has no res_iss_clf_qp_do section


def matched_pid_gains(target: EffectiveGains, template: PidGains) -> PidGains:
    """PD gains with the target's stiffness and damping per axis (ki = 0, the template's integral limit)."""
    return PidGains(kp=target.stiffness.copy(), ki=np.zeros(OUTPUT_DIM), kd=target.damping.copy(),
                    integral_limit=np.asarray(template.integral_limit, float).copy())


def matched_nominal_clf(target: EffectiveGains, care_r: float) -> tuple[float, float]:
    """(q', eps') of a nominal CLF-QP with the target's w_n and zeta (x axis; the CLF gains are the
    same on every axis). ControlConfigError if no eps' in (0, 1] or no q' in [1e-8, 1e8] matches."""
    zeta, omega = float(target.damping_ratio[0]), float(target.natural_frequency[0])

    def zeta_of(log_q: float) -> float:
        return float(clf_effective_gains(ResClf(1.0, math.exp(log_q), care_r), None).damping_ratio[0]) - zeta

    low, high = math.log(1e-8), math.log(1e8)
    if zeta_of(low) * zeta_of(high) > 0:
        raise ControlConfigError(
            f"clf_qp_matched: no CARE weight q gives damping ratio {zeta:.3f}; change res_iss_clf_qp")
    q = math.exp(brentq(zeta_of, low, high, xtol=1e-12, rtol=1e-12))
    k1 = float(clf_effective_gains(ResClf(1.0, q, care_r), None).stiffness[0])
    epsilon = math.sqrt(k1) / omega
    if not 0.0 < epsilon <= 1.0:
        raise ControlConfigError(f"clf_qp_matched: matching w_n = {omega:.3f} rad/s needs eps = {epsilon:.3g} > 1; "
                                 "raise res_iss_clf_qp stiffness")
    return q, epsilon


def res_iss_effective_gains(config: ControlConfig) -> EffectiveGains:
    """Analytic effective gains of the configured RES-ISS-CLF-QP."""
    return clf_effective_gains(ResClf(config.res_iss_clf_qp.epsilon, config.care_q, config.care_r),
                               config.res_iss_clf_qp.epsilon_bar)


def make_pid_matched(description: RobotDescription, config: ControlConfig) -> PidController:
    controller = PidController(description, matched_pid_gains(res_iss_effective_gains(config), config.pid),
                               ResClf(config.lyapunov_epsilon, config.care_q, config.care_r))
    controller.name = "pid_matched"
    return controller


def make_clf_qp_matched(description: RobotDescription, config: ControlConfig) -> ClfQpController:
    q, epsilon = matched_nominal_clf(res_iss_effective_gains(config), config.care_r)
    gains = replace(config.clf_qp, epsilon=epsilon, epsilon_bar=None)
    return ClfQpController("clf_qp_matched", description, gains, q, config.care_r, config.qp)


class AccelerationDisturbanceObserver:
    """Observer of the lumped output-acceleration disturbance d in y_ddot = F_p + G_p u + d (12).

    Continuous form (velocity-residual / generalised-momentum type, in output coordinates):
        z_dot = F_p + G_p u + d_hat,   d_hat = L (y_dot - z)
    so that r = y_dot - z obeys r_dot = d - L r and the estimate is a first-order low pass of d:
        d_hat_dot = L (d - d_hat),  bandwidth L [rad/s] per axis.
    Constant d from d_hat(0) = 0: d_hat(t) = d (1 - exp(-L t)); ramp d = rho t:
    d_hat(t) = rho (t - (1 - exp(-L t)) / L), a lag of rho / L in steady state.

    Sampled form (exact zero-order-hold discretisation over a tick of length T, with the model
    acceleration a_k = F_p + G_p u_k held and d constant over the tick), beta = 1 - exp(-L T):
        r_k = y_dot_k - z_k,  d_hat_k = beta r_k / T,  z_{k+1} = z_k + T a_k + beta r_k,
    which gives d_hat_{k+1} = exp(-L T) d_hat_k + beta d_k with d_k = (y_dot_{k+1} - y_dot_k) / T - a_k
    the tick's mean disturbance, i.e. d_hat_k = d (1 - exp(-L k T)) for a constant d (the
    continuous response at the ticks). The first update initialises z = y_dot (d_hat = 0).
    """

    def __init__(self, bandwidth: float) -> None:
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ControlConfigError(f"control config field 'res_iss_clf_qp_do.observer_bandwidth': must be > 0, "
                                     f"got {bandwidth!r}")
        self.bandwidth = float(bandwidth)
        self.reset()

    def reset(self) -> None:
        self.z: np.ndarray | None = None
        self.estimate = np.zeros(OUTPUT_DIM)
        self._last_time = 0.0
        self._model_acceleration = np.zeros(OUTPUT_DIM)

    def update(self, t: float, y_dot: np.ndarray) -> np.ndarray:
        """Advance to time t [s] with the measured y_dot (6,); returns d_hat (6,) [m/s^2, rad/s^2].

        z_{k+1} = z_k + T (a_k + d_hat_k), r_{k+1} = y_dot_{k+1} - z_{k+1}, d_hat_{k+1} = beta(T) r_{k+1} / T.
        A call with t not after the previous one leaves the estimate unchanged."""
        if self.z is None:
            self.z = np.array(y_dot, dtype=float)
            self._last_time = t
            return self.estimate
        dt = t - self._last_time
        if dt <= 0.0:
            return self.estimate
        self.z = self.z + dt * (self._model_acceleration + self.estimate)
        beta = -math.expm1(-self.bandwidth * dt)
        self.estimate = beta * (np.asarray(y_dot, dtype=float) - self.z) / dt
        self._last_time = t
        return self.estimate

    def commit(self, model_acceleration: np.ndarray) -> None:
        """Model acceleration a_k = F_p + G_p u_k (6,) applied from this tick to the next."""
        self._model_acceleration = np.array(model_acceleration, dtype=float)


class DisturbanceObserverClfQp(ClfQpController):
    """RES-ISS-CLF-QP (17)/(18) with the disturbance estimate in the model: ``res_iss_clf_qp_do``.

    Each tick: d_hat = observer.update(t, y_dot) (AccelerationDisturbanceObserver), then the QP of
    ClfQpController with F_p replaced by F_p + d_hat in the cost ||G_p u + F_p + d_hat - yd_ddot||^2
    and in the CLF row, then observer.commit(F_p + G_p u) (the model acceleration without d_hat).

    Combined ISS argument. With the true y_ddot = F_p + G_p u + d and the estimation error
    e_d = d - d_hat, the CLF row enforces L_FV + L_GV b_hat <= -(c3/eps) V_eps - (1/eps_bar)||L_GV||^2
    (+ slack) for b_hat = F_p + d_hat + G_p u - yd_ddot, so along the true chain
        V_dot = L_FV + L_GV (b_hat + e_d) <= -(c3/eps) V_eps - (1/eps_bar)||L_GV||^2 + L_GV e_d
              <= -(c3/eps) V_eps + (eps_bar/4) ||e_d||^2       (completing the square):
    the ISS term now acts on the estimation error only. The observer error obeys
    e_d_dot = -L e_d + d_dot (continuous form), so ||e_d(t)|| <= exp(-L t)||e_d(0)|| + sup||d_dot|| / L:
    ISS from d_dot; the cascade of the two ISS systems is ISS from (e_d(0), d_dot) to eta. Not
    covered: the sampled-data effect of the 50 Hz tick (L T = 0.4 at the default), measurement noise
    (it enters d_hat with gain ~ L on the velocity noise) and bound saturation (the QP box).

    Linearised (continuous, per axis, PD gains k, d of the CLF part), the loop is the PID
        b = -(d + L) e_dot - (k + L d) e - L k int(e):
    see :meth:`equivalent_gains`; the instantaneous (one-tick) response is the CLF part alone.
    """

    def __init__(self, name: str, description: RobotDescription, gains: ClfQpGains, care_q: float, care_r: float,
                 qp_settings, bandwidth: float) -> None:
        super().__init__(name, description, gains, care_q, care_r, qp_settings)
        self.observer = AccelerationDisturbanceObserver(bandwidth)

    def reset(self) -> None:
        super().reset()
        self.observer.reset()

    def compute(self, t: float, state: np.ndarray, bounds, y_d: np.ndarray, yd_dot: np.ndarray, yd_ddot: np.ndarray,
                W: np.ndarray, F_p: np.ndarray, G_p: np.ndarray, y_dot: np.ndarray | None = None) -> ControlOutput:
        y_dot = euler_rates(state) if y_dot is None else y_dot
        estimate = self.observer.update(t, y_dot)
        out = super().compute(t, state, bounds, y_d, yd_dot, yd_ddot, W, F_p + estimate, G_p, y_dot=y_dot)
        self.observer.commit(F_p + G_p @ out.tensions_proposal)
        return out

    def effective_gains(self, period: float = 0.02) -> EffectiveGains:
        """Gains seen over one tick of `period` [s] from rest: stiffness and damping of the CLF part,
        integral k (1 - exp(-L T)) / T (a constant error e at rest gives a_0 = -k e, then
        d_hat_1 = beta k e: the observer's first-tick integral action; -> L k as T -> 0)."""
        base = clf_effective_gains(self.clf, self.gains.epsilon_bar)
        beta = -math.expm1(-self.observer.bandwidth * period)
        return EffectiveGains(base.stiffness, base.damping, base.stiffness * beta / period)

    def equivalent_gains(self) -> EffectiveGains:
        """Continuous linearised loop with the observer: k + L d, d + L, L k per axis."""
        base, bw = clf_effective_gains(self.clf, self.gains.epsilon_bar), self.observer.bandwidth
        return EffectiveGains(base.stiffness + bw * base.damping, base.damping + bw, bw * base.stiffness)


def make_res_iss_clf_qp_do(description: RobotDescription, config: ControlConfig) -> DisturbanceObserverClfQp:
    bandwidth = getattr(config, "observer_bandwidth", DEFAULT_OBSERVER_BANDWIDTH)
    return DisturbanceObserverClfQp("res_iss_clf_qp_do", description, config.res_iss_clf_qp, config.care_q,
                                    config.care_r, config.qp, bandwidth)


# name -> factory(description, config); controllers.make_controller dispatches here for these names
VARIANT_FACTORIES = {
    "pid_matched": make_pid_matched,
    "clf_qp_matched": make_clf_qp_matched,
    "res_iss_clf_qp_do": make_res_iss_clf_qp_do,
}
