"""Inverse dynamics of the PRR arm (and other serial chains) for ROS 2."""

from .model import ConfigError, RobotModel, load_robot
from .rnea import Dynamics

__all__ = ['ConfigError', 'Dynamics', 'RobotModel', 'load_robot']
