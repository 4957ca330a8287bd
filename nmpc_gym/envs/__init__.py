"""Gymnasium reference-tracking environments."""

from nmpc_gym.envs.arm import TwoLinkArmEnv
from nmpc_gym.envs.base import TrackingEnv, TrackingTask, register_plant_env
from nmpc_gym.envs.pendulum import InvertedPendulumEnv
from nmpc_gym.envs.vanderpol import VanDerPolEnv

__all__ = ["InvertedPendulumEnv", "TrackingEnv", "TrackingTask", "TwoLinkArmEnv", "VanDerPolEnv",
           "register_plant_env"]
