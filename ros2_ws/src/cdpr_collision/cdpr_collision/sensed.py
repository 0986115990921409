"""Detection on an estimated pose (pure numpy): the state estimator's outputs feed the signature
detector (cable contact, cable identity) and the wrench channel of CollisionDetector (platform
contact / payload, from the measured tensions against the dynamics at the estimated pose and
acceleration). Used by the in-process loop and by the detector node when the pose is estimated.

Composition: a cable contact found by the signature detector has priority (kind CABLE, its cable);
otherwise the kind of the wrench channel (PLATFORM / PAYLOAD) when that channel is active; the
per-cable length channel of CollisionDetector is not used (with an FK pose its residuals are the
null-space projections, which flag the wrong cables).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cdpr_common.topics import KIND_CABLE, KIND_NONE
from cdpr_model.cables import compensate_stretch
from cdpr_model.description import RobotDescription
from cdpr_model.timebase import seconds_to_ns

from .detector import CollisionDetector, ContactInterval, DetectionOutput, DetectorConfig
from .estimation import Estimate
from .signature import SignatureConfig, SignatureDetector, SignatureOutput


def default_signature_config(
    tracker: bool, position_std: float = 2.0e-4, angle_std: float = 8.726646259971648e-4
) -> SignatureConfig:
    """The signature detector's noise model: encoders only, or with a tracker of these standard
    deviations [m], [rad] (defaults: the `realistic_tracker` tracker, 0.2 mm and 0.05 deg)."""
    return (
        SignatureConfig(tracker_position_std=position_std, tracker_angle_std=angle_std)
        if tracker
        else SignatureConfig()
    )


class EstimatedPoseDetector:
    """CollisionDetector's wrench channel + SignatureDetector; update() per estimator output."""

    def __init__(
        self, robot: RobotDescription, detector_config: DetectorConfig, signature_config: SignatureConfig
    ) -> None:
        self.wrench_detector = CollisionDetector(robot, detector_config)
        self.signature = SignatureDetector(robot, signature_config)
        self.last_signature: SignatureOutput | None = None
        self._contact = ContactInterval()

    def compensated(
        self, estimate: Estimate, lengths: np.ndarray, rates: np.ndarray, tensions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stretch-compensated (geometric) lengths [m] and rates [m/s] of encoder readings."""
        return compensate_stretch(lengths, rates, tensions, self.wrench_detector.robot.cable_stiffness_ea)

    def update(
        self, estimate: Estimate, lengths: np.ndarray, rates: np.ndarray, tensions: np.ndarray
    ) -> DetectionOutput:
        """lengths/rates: stretch-compensated (geometric) [m], [m/s]; tensions measured [N]. The
        estimate's stamp is in seconds; the DetectionOutput's stamps are integer ns."""
        stamp_ns = seconds_to_ns(estimate.stamp)
        base = self.wrench_detector.update(stamp_ns, estimate.state, lengths, rates, tensions)
        tracker = None if np.isnan(estimate.tracker_stamp) else estimate.tracker_innovation
        sig = self.signature.update(estimate.stamp, estimate.fk_pose, estimate.residual, tracker)
        self.last_signature = sig
        wrench_active, wrench_kind, wrench_onset = self.wrench_detector.wrench_contact
        if sig.cable:
            kind, cable, onset = KIND_CABLE, sig.cable, seconds_to_ns(sig.onset)
        elif wrench_active:
            kind, cable, onset = wrench_kind, 0, wrench_onset
        else:
            kind, cable, onset = KIND_NONE, 0, None
        in_collision = self._contact.update(onset, stamp_ns)  # onset is None exactly for KIND_NONE
        return replace(
            base,
            in_collision=in_collision,
            cable=cable,
            kind=kind,
            onset=self._contact.onset,
            end=self._contact.end,
            residual=estimate.residual,
            contact_cables=(cable,) if cable else (),
        )
