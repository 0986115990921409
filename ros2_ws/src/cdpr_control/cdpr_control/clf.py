"""Rapidly exponentially stabilising control Lyapunov function of the output chain (15).

The output error eta = [y - y_d; y_dot - yd_dot] (12,) obeys the linear chain
eta_dot = F eta + G mu with F = [[0, I6], [0, 0]], G = [0; I6] and mu = y_ddot - yd_ddot = b.
P solves the CARE (15)  F^T P + P F - P G R^-1 G^T P + Q = 0  (Q = q I12, R = I6), and
c3 = lambda_min(Q) / lambda_max(P).  RES scaling with I_eps = diag(I6 / eps, I6):
P_eps = I_eps P I_eps, V_eps = eta^T P_eps eta, L_FV = eta^T (F^T P_eps + P_eps F) eta,
L_GV = 2 eta^T P_eps G, so that dV_eps/dt = L_FV + L_GV mu along the chain.
Per axis with q = 25: P = [[29.580, 5.000], [5.000, 5.916]], lambda_max = 30.593, c3 = 0.8172.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

OUTPUT_DIM = 6
STATE_DIM = 2 * OUTPUT_DIM


def chain_matrices() -> tuple[np.ndarray, np.ndarray]:
    """F (12, 12) and G (12, 6) of the output error chain."""
    f = np.zeros((STATE_DIM, STATE_DIM))
    f[:OUTPUT_DIM, OUTPUT_DIM:] = np.eye(OUTPUT_DIM)
    g = np.vstack((np.zeros((OUTPUT_DIM, OUTPUT_DIM)), np.eye(OUTPUT_DIM)))
    return f, g


def care_solution(q: float = 25.0, r: float = 1.0) -> np.ndarray:
    """P of the CARE (15) with Q = q I12 and R = r I6 (symmetric positive definite)."""
    if not (np.isfinite(q) and q > 0 and np.isfinite(r) and r > 0):
        raise ValueError(f"CARE weights q and r must be positive numbers, got q={q!r}, r={r!r}")
    f, g = chain_matrices()
    p = solve_continuous_are(f, g, q * np.eye(STATE_DIM), r * np.eye(OUTPUT_DIM))
    symmetric: np.ndarray = 0.5 * (p + p.T)
    return symmetric


def care_residual(p: np.ndarray, q: float = 25.0, r: float = 1.0) -> np.ndarray:
    """F^T P + P F - P G R^-1 G^T P + Q (12, 12); zero at the CARE solution."""
    f, g = chain_matrices()
    residual: np.ndarray = f.T @ p + p @ f - p @ g @ g.T @ p / r + q * np.eye(STATE_DIM)
    return residual


@dataclass(frozen=True)
class LyapunovTerms:
    """V_eps [-], L_FV [1/s], L_GV (6,) [s] at one error eta."""

    value: float
    lf: float
    lg: np.ndarray


class ResClf:
    """RES-CLF V_eps(eta) = eta^T P_eps eta for a fixed eps (0 < eps <= 1).

    Attributes: p (CARE solution), p_eps, c3 = lambda_min(Q)/lambda_max(P), epsilon.
    """

    def __init__(self, epsilon: float = 0.5, q: float = 25.0, r: float = 1.0) -> None:
        if not (np.isfinite(epsilon) and 0.0 < epsilon <= 1.0):
            raise ValueError(f"epsilon must be in (0, 1], got {epsilon!r}")
        self.epsilon = float(epsilon)
        self.q, self.r = float(q), float(r)
        self.p = care_solution(q, r)
        self.c3 = float(q / np.linalg.eigvalsh(self.p)[-1])
        scale = np.concatenate((np.full(OUTPUT_DIM, 1.0 / epsilon), np.ones(OUTPUT_DIM)))
        self.p_eps = scale[:, None] * self.p * scale[None, :]
        f, _ = chain_matrices()
        self._lf_matrix = f.T @ self.p_eps + self.p_eps @ f
        self._lg_matrix = 2.0 * self.p_eps[:, OUTPUT_DIM:]  # 2 P_eps G (12, 6)

    @property
    def decay_rate(self) -> float:
        """c3 / eps [1/s]: the RES-CLF's guaranteed exponential rate of V_eps."""
        return self.c3 / self.epsilon

    def terms(self, eta: np.ndarray) -> LyapunovTerms:
        """V_eps, L_FV and L_GV at eta (12,)."""
        value = float(eta @ self.p_eps @ eta)
        lf = float(eta @ self._lf_matrix @ eta)
        lg = eta @ self._lg_matrix
        return LyapunovTerms(value, lf, lg)

    def nominal_feedback(self, eta: np.ndarray) -> np.ndarray:
        """RES-LQR output acceleration mu = -(1/eps) G^T P_eps eta = -L_GV^T / (2 eps) (6,).

        Per axis this is -(p12/eps^2) e - (p22/eps) e_dot: the eps-scaled CARE feedback, used
        only by the fallback when the CLF QP fails.
        """
        gradient: np.ndarray = -(eta @ self._lg_matrix) / (2.0 * self.epsilon)
        return gradient
