"""Robots: their description (``robot.toml`` + MJCF), simulation scene and kinematics."""

from choreo.robot.config import CHAIN_NAMES, CoupledJoint, FallCriteria, JointSpec, RobotConfig, load_config
from choreo.robot.model import Robot
from choreo.robot.registry import list_robots, load_robot, robot_names, validate_robot_name

__all__ = [
    "CHAIN_NAMES", "CoupledJoint", "FallCriteria", "JointSpec", "Robot", "RobotConfig",
    "list_robots", "load_config", "load_robot", "robot_names", "validate_robot_name",
]
