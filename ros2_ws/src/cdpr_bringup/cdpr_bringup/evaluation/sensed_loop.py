"""The in-process front end of a run whose pose is estimated (sensing `realistic*`): sensor
models of the plant (cdpr_sim.sensing) -> state_estimator core -> detection on the estimate,
in the order of the lockstep ROS graph (the tracker samples due at t_k are fused before the
cable sample of t_k is processed, as the estimator node does)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_collision.detector import DetectionOutput, DetectorConfig
from cdpr_collision.estimation import Estimate, EstimatorConfig, StateEstimator
from cdpr_collision.sensed import EstimatedPoseDetector, default_signature_config
from cdpr_collision.signature import SignatureConfig
from cdpr_model.scenario import Scenario
from cdpr_sim.sensing import CableReading, SensingConfig, SensingModel
from cdpr_sim.simulator import Measurement, PlantSimulator


def signature_config_for(sensing: SensingConfig) -> SignatureConfig:
    """The detector's noise model for a sensing configuration (tracker evidence only with a tracker)."""
    return default_signature_config(sensing.tracker, sensing.tracker_position_std, sensing.tracker_angle_std)


@dataclass
class SensedStep:
    reading: CableReading
    estimate: Estimate


class SensedFrontEnd:
    """Sensor models + estimator + detector of one in-process run."""

    def __init__(
        self,
        scenario: Scenario,
        sensing: SensingConfig,
        detector_config: DetectorConfig,
        estimator_config: EstimatorConfig = EstimatorConfig(),
    ) -> None:
        robot = scenario.robot
        self.model = SensingModel(robot, sensing, scenario.plant_rate)
        start = np.concatenate((scenario.start_position, scenario.start_orientation))
        self.estimator = StateEstimator(robot, start, estimator_config)
        self.detector = EstimatedPoseDetector(robot, detector_config, signature_config_for(sensing))
        self.last: SensedStep | None = None

    def step(self, k: int, t: float, plant: PlantSimulator) -> tuple[Measurement, DetectionOutput]:
        truth = plant.true_measurement()
        reading = self.model.cable_reading(truth.lengths, truth.length_rates, truth.tensions)
        for sample in self.model.tracker_samples(k, plant.state[:6]):
            self.estimator.add_tracker(sample.stamp, sample.pose)
        estimate = self.estimator.update(t, reading.lengths, reading.length_rates, reading.tensions)
        lengths, rates = self.detector.compensated(estimate, reading.lengths, reading.length_rates, reading.tensions)
        detection = self.detector.update(estimate, lengths, rates, reading.tensions)
        self.last = SensedStep(reading, estimate)
        return Measurement(t, estimate.state, reading.lengths, reading.length_rates, reading.tensions), detection
