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

from cdpr_common.topics import QP_SOLVED
from cdpr_model.description import RobotDescription
from cdpr_model.qp import QPResult, QPSettings, solve_box_qp

from .clf import OUTPUT_DIM, ResClf
from .controllers import (
    _ROW_NORM_MIN,
    ClfQpController,
    ClfQpGains,
    ControlConfig,
    ControlConfigError,
    ControlInputs,
    ControllerFactory,
    ControlOutput,
    PidController,
    PidGains,
    output_error,
    pid_saturation,
    qp_status_code,
)
from .gains import EffectiveGains, clf_effective_gains

DEFAULT_OBSERVER_BANDWIDTH = 20.0  # rad/s, used when control.yaml has no res_iss_clf_qp_do section


def observer_noise_gain(bandwidth: float, period: float) -> float:
    """RMS gain [1/s] from white velocity-measurement noise n_k (std sigma) to d_hat_k of the sampled
    AccelerationDisturbanceObserver: d_hat_k = (beta/T)(n_k - s_k) with s_{k+1} = (1 - beta) s_k + beta n_k,
    so var(d_hat) = (beta/T)^2 sigma^2 (1 + beta/(2 - beta)) = (beta/T)^2 sigma^2 2/(2 - beta), beta = 1 - exp(-L T)."""
    beta = -math.expm1(-bandwidth * period)
    return beta / period * math.sqrt(2.0 / (2.0 - beta))


def noise_matched_bandwidth(damping: float, period: float) -> float:
    """Observer bandwidth L [rad/s] whose velocity-noise gain (observer_noise_gain) equals the CLF's own
    velocity-noise gain, its damping d [1/s] (b = ... - d e_dot): the observer may at most double the
    variance of the velocity noise in the commanded acceleration. Independent of the noise level (both
    gains scale with it) and of the scenario; depends on the tick T [s] and the CLF gains only."""
    if not (damping > 0 and period > 0 and damping * period < 1.0):
        raise ControlConfigError(
            f"noise_matched_bandwidth: need damping > 0, period > 0 and damping * period < 1; "
            f"got damping {damping!r}, period {period!r}"
        )
    beta = brentq(
        lambda b: observer_noise_gain(-math.log1p(-b) / period, period) - damping, 1e-12, 1.0 - 1e-12, xtol=1e-14
    )
    return -math.log1p(-beta) / period


def matched_pid_gains(target: EffectiveGains, template: PidGains) -> PidGains:
    """PD gains with the target's stiffness and damping per axis (ki = 0, the template's integral limit)."""
    return PidGains(
        kp=target.stiffness.copy(),
        ki=np.zeros(OUTPUT_DIM),
        kd=target.damping.copy(),
        integral_limit=np.asarray(template.integral_limit, float).copy(),
    )


def matched_nominal_clf(target: EffectiveGains, care_r: float) -> tuple[float, float]:
    """(q', eps') of a nominal CLF-QP with the target's w_n and zeta (x axis; the CLF gains are the
    same on every axis). ControlConfigError if no eps' in (0, 1] or no q' in [1e-8, 1e8] matches."""
    zeta, omega = float(target.damping_ratio[0]), float(target.natural_frequency[0])

    def zeta_of(log_q: float) -> float:
        return float(clf_effective_gains(ResClf(1.0, math.exp(log_q), care_r), None).damping_ratio[0]) - zeta

    low, high = math.log(1e-8), math.log(1e8)
    if zeta_of(low) * zeta_of(high) > 0:
        raise ControlConfigError(
            f"clf_qp_matched: no CARE weight q gives damping ratio {zeta:.3f}; change res_iss_clf_qp"
        )
    q = math.exp(brentq(zeta_of, low, high, xtol=1e-12, rtol=1e-12))
    k1 = float(clf_effective_gains(ResClf(1.0, q, care_r), None).stiffness[0])
    epsilon = math.sqrt(k1) / omega
    if not 0.0 < epsilon <= 1.0:
        raise ControlConfigError(
            f"clf_qp_matched: matching w_n = {omega:.3f} rad/s needs eps = {epsilon:.3g} > 1; "
            "raise res_iss_clf_qp stiffness"
        )
    return q, epsilon


def res_iss_effective_gains(config: ControlConfig) -> EffectiveGains:
    """Analytic effective gains of the configured RES-ISS-CLF-QP."""
    return clf_effective_gains(
        ResClf(config.res_iss_clf_qp.epsilon, config.care_q, config.care_r), config.res_iss_clf_qp.epsilon_bar
    )


def make_pid_matched(description: RobotDescription, config: ControlConfig, control_period: float) -> PidController:
    controller = PidController(
        description,
        matched_pid_gains(res_iss_effective_gains(config), config.pid),
        ResClf(config.lyapunov_epsilon, config.care_q, config.care_r),
        max_step=2 * control_period,
        saturation=pid_saturation(config),
    )
    controller.name = "pid_matched"
    return controller


def make_clf_qp_matched(description: RobotDescription, config: ControlConfig, _period: float) -> ClfQpController:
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
            raise ControlConfigError(
                f"control config field 'res_iss_clf_qp_do.observer_bandwidth': must be > 0, got {bandwidth!r}"
            )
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


def _row_lengths(rows: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows (k, n): what np.linalg.norm(rows, axis=1) computes for real rows
    (sqrt of the summed squares), without its overhead."""
    lengths: np.ndarray = np.sqrt(np.add.reduce(rows * rows, axis=1))
    return lengths


class DisturbanceObserverClfQp(ClfQpController):
    """RES-ISS-CLF-QP (17)/(18) with the disturbance estimate in the model and one CLF row per output
    axis: ``res_iss_clf_qp_do``.

    Each tick: d_hat = observer.update(t, y_dot) (AccelerationDisturbanceObserver), then the QP with
    F_p replaced by F_p + d_hat in the cost ||G_p u + F_p + d_hat - yd_ddot||^2 and in the CLF rows,
    then observer.commit(F_p + G_p u) (the model acceleration without d_hat).

    Per-axis rows (:meth:`axis_terms`, :meth:`_compute_per_axis`; ``per_axis_rows=False`` gives the
    single row of ClfQpController). P_eps is block diagonal per axis, V_eps = sum_i V_i, and the six rows
        L_FV_i + L_GV_i b_hat_i <= -(c3/eps) V_i - (1/eps_bar) L_GV_i^2 + delta_i
    sum to the single RES-ISS row (with delta = sum delta_i), so every guarantee of the single row is
    kept; in addition each axis decays on its own. Why: with one row, the min-norm QP leaves the row
    inactive whenever the *total* V_eps decays fast enough, and then applies pure feed-forward; on
    `reference` (single row, L = 20) the position error grew from 0.34 mm to its maximum 3.55 mm at
    t = 6.66 s, 1.1 s after the contact transient, while the orientation part of V_eps was decaying
    (slack 0: row inactive from 5.9 s to 6.3 s). With per-axis rows the maximum is 1.03 mm (5.70 s).
    The analytic gains are unchanged: at rest with an error on one axis only that axis's row is active
    and it is the single row.

    Combined ISS argument. With the true y_ddot = F_p + G_p u + d and the estimation error
    e_d = d - d_hat, each row enforces L_FV_i + L_GV_i b_hat_i <= -(c3/eps) V_i - (1/eps_bar) L_GV_i^2 (+ delta_i)
    for b_hat = F_p + d_hat + G_p u - yd_ddot, so along the true chain
        V_i_dot = L_FV_i + L_GV_i (b_hat_i + e_d,i) <= -(c3/eps) V_i - (1/eps_bar) L_GV_i^2 + L_GV_i e_d,i
                <= -(c3/eps) V_i + (eps_bar/4) e_d,i^2       (completing the square):
    the ISS term acts on the estimation error of that axis only, and summing gives
    V_eps_dot <= -(c3/eps) V_eps + (eps_bar/4)||e_d||^2. The observer error obeys e_d_dot = -L e_d + d_dot
    (continuous form), so ||e_d(t)|| <= exp(-L t)||e_d(0)|| + sup||d_dot|| / L: ISS from d_dot; the cascade
    of the two ISS systems is ISS from (e_d(0), d_dot) to eta. Assumed: the disturbance is lumped on the
    output acceleration (matched, any cause: wrapped cable, push, model error), the rows are feasible
    without slack (the box can make delta_i > 0: the guarantee then holds with delta_i added), the
    continuous chain. Not covered: the sampled-data effect of the tick (L T = 0.2 at the default),
    measurement noise (it enters d_hat with the RMS gain observer_noise_gain, ~ the CLF damping at the
    default bandwidth, noise_matched_bandwidth) and bound saturation (the QP box).

    Linearised (continuous, per axis, PD gains k, d of the CLF part), the loop is the PID
        b = -(d + L) e_dot - (k + L d) e - L k int(e):
    see :meth:`equivalent_gains`; the instantaneous (one-tick) response is the CLF part alone.
    """

    def __init__(
        self,
        name: str,
        description: RobotDescription,
        gains: ClfQpGains,
        care_q: float,
        care_r: float,
        qp_settings: QPSettings,
        bandwidth: float,
        per_axis_rows: bool = True,
    ) -> None:
        super().__init__(name, description, gains, care_q, care_r, qp_settings)
        self.observer = AccelerationDisturbanceObserver(bandwidth)
        self.per_axis_rows = bool(per_axis_rows)
        n, p = OUTPUT_DIM, self.clf.p_eps
        # the per-axis blocks [[p11, p12], [p12, p22]] of P_eps (axis_terms), read once
        self._axis_blocks = (np.diag(p[:n, :n]).copy(), np.diag(p[:n, n:]).copy(), np.diag(p[n:, n:]).copy())

    def reset(self) -> None:
        super().reset()
        self.observer.reset()

    def compute(self, inputs: ControlInputs) -> ControlOutput:
        estimate = self.observer.update(inputs.time, inputs.y_dot)
        i = inputs  # the model with the disturbance estimate: dataclasses.replace(inputs, F_p=F_p + d_hat)
        observed = ControlInputs(
            i.time, i.state, i.lower, i.upper, i.y_d, i.yd_dot, i.yd_ddot, i.W, i.F_p + estimate, i.G_p, i.y_dot
        )
        out = self._compute_per_axis(observed) if self.per_axis_rows else super().compute(observed)
        self.observer.commit(inputs.F_p + inputs.G_p @ out.tensions_proposal)
        return out

    def axis_terms(self, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per output axis i (6): V_i = eta_i^T P_eps,i eta_i, L_FV_i, L_GV_i (the i-th entry of L_GV;
        the other entries of that row are 0) and decay_i = (c3/eps) V_i + (1/eps_bar) L_GV_i^2.

        P_eps is block diagonal per axis (Q = q I12, R = r I6 on the decoupled chain), so
        V_eps = sum_i V_i, L_FV = sum_i L_FV_i, ||L_GV||^2 = sum_i L_GV_i^2: the six rows sum to the
        single CLF row of ClfQpController."""
        n = OUTPUT_DIM
        e, e_dot = eta[:n], eta[n:]
        p11, p12, p22 = self._axis_blocks
        value = p11 * e * e + 2.0 * p12 * e * e_dot + p22 * e_dot * e_dot
        lf = 2.0 * (p11 * e + p12 * e_dot) * e_dot  # d/dt along eta_dot = F eta: e_dot = e_dot, e_ddot = 0
        lg = 2.0 * (p12 * e + p22 * e_dot)
        decay = self.clf.decay_rate * value + self._iss_gain * lg * lg
        return value, lf, lg, decay

    def _compute_per_axis(self, inputs: ControlInputs) -> ControlOutput:
        """The QP of ClfQpController with the CLF row split into the six per-axis rows of
        :meth:`axis_terms`, each with its own slack delta_i >= 0 (weight p_delta, scaled as there):
            min ||G_p u + F_p - yd_ddot||^2 + lambda ||u||^2 + p_delta sum_i delta_i^2
            s.t. L_FV_i + L_GV_i (F_p + G_p u - yd_ddot)_i + decay_i <= delta_i,  lower <= u <= upper.
        A row with L_GV_i G_p[i] = 0 does not depend on u and is left out (delta_i = max(0, LHS_i)).
        Reported: V, rate and bound are the sums over the axes (those of the single row), slack = sum_i delta_i,
        so rate <= bound + slack holds as for ClfQpController."""
        lower, upper, W, G_p = inputs.lower, inputs.upper, inputs.W, inputs.G_p
        m = G_p.shape[1]
        eta = output_error(inputs.state, inputs.y_dot, inputs.y_d, inputs.yd_dot)
        value, lf, lg, decay = self.axis_terms(eta)
        drift = inputs.F_p - inputs.yd_ddot
        rows_u = lg[:, None] * G_p  # (6, m): d(L_GV_i b_i)/du
        active = np.flatnonzero(_row_lengths(rows_u) > _ROW_NORM_MIN)
        rhs = -lf - lg * drift - decay  # row i: rows_u[i] u - delta_i <= rhs_i
        result = self._solve_with_axis_rows(G_p, drift, rows_u[active], rhs[active], lower, upper)
        n_rows = active.size
        status = qp_status_code(result.status, bool(np.isfinite(result.x).all()))
        solve_time, iterations, fallback = result.solve_time, result.iterations, ""
        if status == QP_SOLVED:
            u = np.minimum(np.maximum(result.x[:m], lower), upper)  # np.clip's values without its wrapper
        else:
            u, extra_time, extra_iter, fallback = self._fallback(eta, W, G_p, drift, lower, upper)
            solve_time, iterations = solve_time + extra_time, iterations + extra_iter
        axis_rate = lf + lg * (drift + G_p @ u)
        slack_axes = np.maximum(axis_rate + decay, 0.0)  # rows left out, or the fallback's relaxation
        if status == QP_SOLVED and n_rows:
            slack_axes[active] = np.maximum(result.x[m:] * self._slack_scale, 0.0)
        self._previous = u
        return ControlOutput(
            u,
            W @ u,
            float(value.sum()),
            float(axis_rate.sum()),
            -float(decay.sum()),
            float(slack_axes.sum()),
            eta,
            status,
            solve_time,
            iterations,
            fallback,
        )

    def _solve_with_axis_rows(
        self,
        G_p: np.ndarray,
        drift: np.ndarray,
        rows_u: np.ndarray,
        rhs: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> QPResult:
        """The QP in z = (u, delta_s) (m + n): H = 2 blockdiag(G_p^T G_p + lambda I, I_n),
        g = [2 G_p^T drift; 0], rows [rows_u, -I_n / sqrt(p_delta)] z <= rhs (each row normalised),
        box [lower, 0] <= z <= [upper, inf]. rows_u (n, m) and rhs (n,) of the rows that depend on u."""
        m, n_rows = G_p.shape[1], rows_u.shape[0]
        hessian = np.zeros((m + n_rows, m + n_rows))
        hessian[:m, :m] = G_p.T @ G_p
        hessian.flat[: m * (m + n_rows + 1) : m + n_rows + 1] += self.gains.regularization  # u's diagonal
        hessian[m:, m:] = np.eye(n_rows)
        hessian *= 2.0
        gradient = np.concatenate((2.0 * (G_p.T @ drift), np.zeros(n_rows)))
        box_low = np.concatenate((lower, np.zeros(n_rows)))
        box_up = np.concatenate((upper, np.full(n_rows, np.inf)))
        if not n_rows:
            return solve_box_qp(hessian, gradient, box_low, box_up, settings=self.qp_settings)
        rows = np.hstack((rows_u, -self._slack_scale * np.eye(n_rows)))
        row_norms = _row_lengths(rows)
        return solve_box_qp(
            hessian,
            gradient,
            box_low,
            box_up,
            in_matrix=rows / row_norms[:, None],
            in_lower=np.full(n_rows, -np.inf),
            in_upper=rhs / row_norms,
            settings=self.qp_settings,
        )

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


def make_res_iss_clf_qp_do(
    description: RobotDescription, config: ControlConfig, _period: float
) -> DisturbanceObserverClfQp:
    bandwidth = getattr(config, "observer_bandwidth", DEFAULT_OBSERVER_BANDWIDTH)
    return DisturbanceObserverClfQp(
        "res_iss_clf_qp_do", description, config.res_iss_clf_qp, config.care_q, config.care_r, config.qp, bandwidth
    )


# name -> factory(description, config, control period [s]); controllers.make_controller dispatches here for these names
VARIANT_FACTORIES: dict[str, ControllerFactory] = {
    "pid_matched": make_pid_matched,
    "clf_qp_matched": make_clf_qp_matched,
    "res_iss_clf_qp_do": make_res_iss_clf_qp_do,
}
