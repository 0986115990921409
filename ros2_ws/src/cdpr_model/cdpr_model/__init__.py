"""cdpr_model: robot description, kinematics, dynamics and wrench feasibility (numpy, no rclpy)."""

from .description import DescriptionError, RobotDescription, load_description

__all__ = ["DescriptionError", "RobotDescription", "load_description"]
