"""Vectorized multi-robot simulator core (numpy/numba only; never imports rclpy)."""
from .config import SimConfig
from .scenario import DEFAULT_RADIUS, RobotSpec, Scenario, ScenarioError
from .world import (OUTCOME_NAMES, REWARD_TERMS, MultiRobotSim, Observation, WorldState)

__all__ = ["SimConfig", "RobotSpec", "Scenario", "ScenarioError", "DEFAULT_RADIUS", "MultiRobotSim",
           "Observation", "WorldState", "OUTCOME_NAMES", "REWARD_TERMS"]
