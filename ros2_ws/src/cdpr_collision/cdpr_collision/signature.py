"""Cable-contact detection and identification on an *estimated* pose by residual signatures, and
the identifiability analysis (pure numpy).

Model. A contact on cable i lengthens its path by delta >= 0 [m]. With the pose from FK of the
encoders, l = l(x) + delta e_i + n_e (n_e encoder noise, sigma_e), the FK pose absorbs the part
of delta e_i in the range of J = dl/dx (m x 6): x_fk = x + J^+ delta e_i, and the FK residual is
r = (I - J J^+) delta e_i + ... = N N^T delta e_i, N (m x (m-6)) an orthonormal basis of the
null space of J^T. Whitened encoder evidence z_e = N^T r / sigma_l (m-6 values, unit variance
under no contact), cable signature s_e,i = N^T e_i / sigma_l.
With a tracker pose y(s) at capture stamp s, the innovation against the FK pose of the same stamp
is e = y(s) - x_fk(s) = -J^+ delta e_i + n_t - J^+ n_e; whitened by the Cholesky factor of
C = Sigma_t + sigma_l^2 (J^T J)^-1: z_t = L^-1 e, s_t,i = -L^-1 J^+ e_i.
Stacked z = [z_e; z_t], signatures S = [s_e; s_t] (k x m). For each cable the generalised
likelihood-ratio statistic with the estimate delta_i = s_i.z / |s_i|^2 >= 0 is
T_i = (s_i.z)^2 / |s_i|^2 (chi^2 with 1 dof when cable i is in contact and delta = 0).
Decision on the evidence of the mean residual/innovation of the last N samples (N = `window`):
cable i enters contact when
N T_i(z_bar) > `onset_statistic` for the cable of largest T_i with delta_i > 0 (the identified
cable); it leaves contact after `end_samples` samples with N T_i < `release_statistic`.
Only one cable is reported at a time (the matched one); the others are never flagged.

Identifiability. Cables i and j can be told apart by this test iff their signatures are not
parallel: cos_ij = s_i.s_j / (|s_i| |s_j|) near +1 means the same residual pattern (a contact
on i cannot be told from one on j), near -1 is resolved by the sign of delta. `signature_table`
gives, per cable, the sensitivity |s_i| (whitened residual per metre of extra length) and the
closest other cable with its cosine, for lengths only and with a tracker.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import null_space

from cdpr_model.cables import length_jacobian
from cdpr_model.description import RobotDescription


@dataclass(frozen=True)
class SignatureConfig:
    """length_noise_std sigma_l [m] (encoder noise and stretch-compensation error of the FK
    residual), tracker_position_std [m], tracker_angle_std [rad] (0: no tracker evidence),
    window N, onset/release statistics (chi^2 values of N T_i), end_samples, warmup_samples."""

    length_noise_std: float = 6.0e-5
    tracker_position_std: float = 0.0
    tracker_angle_std: float = 0.0
    window: int = 3
    onset_statistic: float = 36.0
    release_statistic: float = 9.0
    end_samples: int = 3
    warmup_samples: int = 20


def encoder_signatures(
    robot: RobotDescription, pose: np.ndarray, length_noise_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """(N^T / sigma_l ((m-6) x m): maps an FK residual to whitened evidence, and equals the cable
    signatures column by column; J (m x 6) at pose)."""
    _, jac = length_jacobian(robot.exit_points, robot.anchors, pose)
    basis = null_space(jac.T)
    return basis.T / length_noise_std, jac


def tracker_whitening(
    jac: np.ndarray, length_noise_std: float, position_std: float, angle_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """(L^-1 (6 x 6), signatures -L^-1 J^+ (6 x m)) for the tracker innovation, C = L L^T =
    Sigma_t + sigma_l^2 (J^T J)^-1."""
    covariance = np.diag(np.repeat([position_std**2, angle_std**2], 3)) + length_noise_std**2 * np.linalg.inv(
        jac.T @ jac
    )
    inverse_factor = np.linalg.inv(np.linalg.cholesky(covariance))
    return inverse_factor, -inverse_factor @ np.linalg.pinv(jac)


def match(z: np.ndarray, signatures: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T (m,), delta (m,) [m]) of every cable hypothesis for the whitened evidence z (k,)."""
    norms = np.einsum("ij,ij->j", signatures, signatures)
    projection = z @ signatures
    return projection**2 / norms, projection / norms


@dataclass(frozen=True)
class SignatureOutput:
    """stamp [s]; cable 1..m in contact (0 none); onset/end [s]; statistic (m,) N T_i; extra
    length estimate (m,) [m]; evidence (k,) whitened z; ambiguous: the other cables whose signature
    has a cosine > AMBIGUITY_COSINE with the reported one (they cannot be told apart from it)."""

    stamp: float
    cable: int
    onset: float
    end: float
    statistic: np.ndarray
    extra_length: np.ndarray
    evidence: np.ndarray
    ambiguous: tuple[int, ...] = ()


AMBIGUITY_COSINE = 0.99


class SignatureDetector:
    """Stateful detector on estimator outputs; call update() once per cable sample."""

    def __init__(self, robot: RobotDescription, config: SignatureConfig = SignatureConfig()) -> None:
        self.robot = robot
        self.config = config
        self.window: list[np.ndarray] = []
        self.samples = 0
        self.cable = 0
        self.onset = 0.0
        self.end = 0.0
        self.below = 0

    @property
    def uses_tracker(self) -> bool:
        return self.config.tracker_position_std > 0.0 and self.config.tracker_angle_std > 0.0

    def evidence(
        self, fk_pose: np.ndarray, residual: np.ndarray, tracker_innovation: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(z (k,), S (k x m)) at the FK pose from the FK residual (m,) [m] and the tracker
        innovation (6,) [m, rad] (None: encoder evidence only)."""
        c = self.config
        encoder, jac = encoder_signatures(self.robot, fk_pose, c.length_noise_std)
        z, signatures = encoder @ residual, encoder
        if tracker_innovation is not None and self.uses_tracker:
            whiten, tracker_sig = tracker_whitening(
                jac, c.length_noise_std, c.tracker_position_std, c.tracker_angle_std
            )
            z = np.concatenate((z, whiten @ tracker_innovation))
            signatures = np.vstack((signatures, tracker_sig))
        return z, signatures

    def update(
        self, stamp: float, fk_pose: np.ndarray, residual: np.ndarray, tracker_innovation: np.ndarray | None = None
    ) -> SignatureOutput:
        c = self.config
        raw = (
            residual
            if tracker_innovation is None or not self.uses_tracker
            else np.concatenate((residual, tracker_innovation))
        )
        if self.window and self.window[0].shape != raw.shape:
            self.window = []  # the tracker evidence appeared: restart the window
        self.window.append(raw)  # raw (physical) values: the null-space basis may turn between samples
        if len(self.window) > c.window:
            self.window.pop(0)
        self.samples += 1
        mean = np.mean(self.window, axis=0)
        m = self.robot.cable_count
        z, signatures = self.evidence(fk_pose, mean[:m], mean[m:] if mean.size > m else None)
        statistic, delta = match(z, signatures)
        statistic = statistic * len(self.window)
        ready = len(self.window) == c.window and self.samples > c.warmup_samples
        if self.cable:
            i = self.cable - 1
            quiet = statistic[i] < c.release_statistic or delta[i] <= 0.0
            self.below = self.below + 1 if quiet else 0
            if self.below >= c.end_samples:
                self.cable, self.end, self.below = 0, float(stamp), 0
        elif ready:
            candidates = np.where(delta > 0.0, statistic, -np.inf)
            best = int(np.argmax(candidates))
            if candidates[best] > c.onset_statistic:
                self.cable, self.onset, self.end, self.below = best + 1, float(stamp), 0.0, 0
        ambiguous: tuple[int, ...] = ()
        if self.cable:
            cos = signature_cosines(signatures)[self.cable - 1]
            ambiguous = tuple(int(j) + 1 for j in np.flatnonzero(cos > AMBIGUITY_COSINE) if j != self.cable - 1)
        return SignatureOutput(float(stamp), self.cable, self.onset, self.end, statistic, delta, z, ambiguous)


def signature_cosines(signatures: np.ndarray) -> np.ndarray:
    """(m x m) cosines between cable signatures (columns of S)."""
    unit = signatures / np.linalg.norm(signatures, axis=0)
    cosines: np.ndarray = unit.T @ unit
    return cosines


def closest_signatures(signatures: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cable i of the signatures S (k x m, one column a cable): the sensitivity |s_i| (m,) [in
    the units of S], the index j != i (m,) of the most similar other cable (largest cosine) and
    that cosine (m,)."""
    cos = signature_cosines(signatures)
    np.fill_diagonal(cos, -np.inf)
    closest = np.argmax(cos, axis=1)
    return np.linalg.norm(signatures, axis=0), closest, cos[np.arange(closest.size), closest]


def signature_table(robot: RobotDescription, pose: np.ndarray, config: SignatureConfig) -> list[dict[str, Any]]:
    """Per cable at `pose`: sensitivity |s_i| [1/m] and the most similar other cable (largest
    cosine) with lengths only ('encoders') and with the tracker ('tracker', if configured).
    Extra length needed for detection at statistic gamma with one sample: sqrt(gamma) / |s_i|."""
    detector = SignatureDetector(robot, config)
    rows = []
    encoder, jac = encoder_signatures(robot, pose, config.length_noise_std)
    sets = {"encoders": encoder}
    if detector.uses_tracker:
        _, tracker_sig = tracker_whitening(
            jac, config.length_noise_std, config.tracker_position_std, config.tracker_angle_std
        )
        sets["tracker"] = np.vstack((encoder, tracker_sig))
    for name, signatures in sets.items():
        norms, closest, cosine = closest_signatures(signatures)
        for i in range(robot.cable_count):
            rows.append(
                {
                    "sensors": name,
                    "cable": i + 1,
                    "sensitivity": float(norms[i]),
                    "closest": int(closest[i]) + 1,
                    "cosine": float(cosine[i]),
                }
            )
    return rows


def wrench_deflection_subspaces(robot: RobotDescription, pose: np.ndarray) -> np.ndarray:
    """(m, 6, 2) orthonormal bases of the wrench change a deflection of cable i can cause: its
    force at B_i turns away from u_i, so Delta w = tau_i [a; (R b_i) x a] with a _|_ u_i (2-D)."""
    from cdpr_model.kinematics import rotation_zyx, straight_cables

    lever = robot.anchors @ rotation_zyx(pose[3:6]).T
    _, units = straight_cables(robot.exit_points, pose[0:3] + lever)
    bases = []
    for u, r in zip(units, lever):
        perpendicular = null_space(u[None, :])  # (3, 2)
        span = np.vstack((perpendicular, np.cross(r, perpendicular.T).T))
        q, _ = np.linalg.qr(span)
        bases.append(q)
    return np.array(bases)


def wrench_separation(robot: RobotDescription, pose: np.ndarray) -> np.ndarray:
    """(m, m) smallest principal angle [rad] between the wrench-deflection subspaces of cables i, j
    (0: some deflection of i gives the same wrench residual direction as one of j)."""
    bases = wrench_deflection_subspaces(robot, pose)
    m = len(bases)
    angles = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            sigma = np.linalg.svd(bases[i].T @ bases[j], compute_uv=False)
            angles[i, j] = float(np.arccos(np.clip(sigma.max(), -1.0, 1.0)))
    return angles
