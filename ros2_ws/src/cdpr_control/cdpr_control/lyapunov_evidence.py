"""Lyapunov evidence measured along a recorded trajectory (not the model's own terms).

Inputs are what a run records: times t_k [s], the platform state x_k (12,), the reference
(y_d, yd_dot) at the same stamps and the applied tensions u_k (m,). With the controller's RES-CLF
(P_eps, c3/eps) and ISS gain eps_bar:

- V_k = eta_k^T P_eps eta_k with eta_k = [y_k - y_d,k; y_dot_k - yd_dot,k] from the recorded
  state and reference (angles wrapped);
- measured rate  V_dot_k = (V_{k+1} - V_k) / (t_{k+1} - t_k)  (forward difference, at t_k);
- disturbance on the output acceleration  d_hat_k = (y_dot_{k+1} - y_dot_k) / (t_{k+1} - t_k)
  - (F_p + G_p u_k)  (12) with F_p, G_p from cdpr_model at x_k (straight cables): what the model
  does not explain (wrap torque, arm force, sampling, model error);
- ISS bound. The CLF row enforces (model) L_FV + L_GV b <= -(c3/eps) V - (1/eps_bar)||L_GV||^2;
  with the true acceleration b + d this gives V_dot <= -(c3/eps) V + (eps_bar/4)||d||^2, hence
  the comparison solution  V_bar_{k+1} = exp(-l T) V_bar_k + (1 - exp(-l T)) / l (eps_bar/4)||d_hat_k||^2,
  l = c3/eps, V_bar_0 = V_0: V_k <= V_bar_k is what the guarantee predicts for the measured
  disturbance (continuous time, exact model terms, the row satisfied without slack).

What this covers: the continuous-time inequality for the error chain with the disturbance lumped on
the output acceleration. Not covered: the zero-order hold between ticks (the row holds at t_k, not
in between), the bound saturation (slack > 0 relaxes the row), measurement noise in eta, and the
finite-difference error of d_hat (O(T) in the acceleration change).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.dynamics import output_dynamics
from cdpr_model.kinematics import straight_wrench_matrix

from .clf import OUTPUT_DIM, ResClf
from .controllers import euler_rates, wrap_angle


@dataclass(frozen=True)
class LyapunovEvidence:
    """Per recorded sample k (n,): time [s], V [-], measured V_dot [1/s] (last = nan), |d_hat|
    [mixed m/s^2, rad/s^2] (last = nan), d_hat (n, 6), ISS comparison bound V_bar [-] (inf without ISS term)."""

    time: np.ndarray
    value: np.ndarray
    rate: np.ndarray
    disturbance: np.ndarray
    disturbance_norm: np.ndarray
    iss_bound: np.ndarray

    @property
    def bound_respected(self) -> np.ndarray:
        """V_k <= V_bar_k (1e-9 relative tolerance), (n,) bool."""
        return self.value <= self.iss_bound * (1 + 1e-9) + 1e-15


def recorded_error(states: np.ndarray, y_d: np.ndarray, yd_dot: np.ndarray) -> np.ndarray:
    """eta (n, 12) from recorded states (n, 12) and references (n, 6) x 2; angles wrapped."""
    y_dot = np.array([euler_rates(x) for x in states])
    pos = np.concatenate((states[:, 0:3] - y_d[:, 0:3], wrap_angle(states[:, 3:6] - y_d[:, 3:6])), axis=1)
    return np.concatenate((pos, y_dot - yd_dot), axis=1)


def output_disturbance(
    description: RobotDescription, times: np.ndarray, states: np.ndarray, tensions: np.ndarray
) -> np.ndarray:
    """d_hat (n, 6): (y_dot_{k+1} - y_dot_k)/T_k - (F_p + G_p u_k) at x_k; last row nan."""
    n = times.size
    y_dot = np.array([euler_rates(x) for x in states])
    out = np.full((n, OUTPUT_DIM), np.nan)
    for k in range(n - 1):
        x = states[k]
        W = straight_wrench_matrix(description.exit_points, description.anchors, x[0:3], x[3:6])
        F_p, G_p, _ = output_dynamics(description, x, W)
        out[k] = (y_dot[k + 1] - y_dot[k]) / (times[k + 1] - times[k]) - (F_p + G_p @ tensions[k])
    return out


def lyapunov_evidence(
    clf: ResClf,
    epsilon_bar: float | None,
    description: RobotDescription,
    times: np.ndarray,
    states: np.ndarray,
    y_d: np.ndarray,
    yd_dot: np.ndarray,
    tensions: np.ndarray,
) -> LyapunovEvidence:
    """V, measured V_dot, d_hat and the ISS comparison bound along a recorded trajectory (module docstring)."""
    times = np.asarray(times, float)
    eta = recorded_error(np.asarray(states, float), np.asarray(y_d, float), np.asarray(yd_dot, float))
    value = np.einsum("ki,ij,kj->k", eta, clf.p_eps, eta)
    rate = np.full(times.size, np.nan)
    rate[:-1] = np.diff(value) / np.diff(times)
    dist = output_disturbance(description, times, np.asarray(states, float), np.asarray(tensions, float))
    norm = np.linalg.norm(dist, axis=1)
    bound = np.full(times.size, np.inf)
    if epsilon_bar is not None and times.size:
        lam = clf.decay_rate
        bound[0] = value[0]
        for k in range(times.size - 1):
            decay = np.exp(-lam * (times[k + 1] - times[k]))
            bound[k + 1] = decay * bound[k] + (1 - decay) / lam * (epsilon_bar / 4.0) * norm[k] ** 2
    return LyapunovEvidence(times, value, rate, dist, norm, bound)


def clf_row_margin(lyapunov_rate: np.ndarray, lyapunov_bound: np.ndarray, slack: np.ndarray) -> np.ndarray:
    """Margin of the CLF row (model terms): bound + slack - LHS [1/s] (>= 0 when the row holds)."""
    margin: np.ndarray = np.asarray(lyapunov_bound) + np.asarray(slack) - np.asarray(lyapunov_rate)
    return margin


__all__ = ["LyapunovEvidence", "clf_row_margin", "lyapunov_evidence", "output_disturbance", "recorded_error"]
