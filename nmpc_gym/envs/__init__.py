"""Gymnasium reference-tracking environments."""

from nmpc_gym.envs.arm import TwoLinkArmEnv, TwoLinkArmVectorEnv
from nmpc_gym.envs.base import TrackingEnv, register_plant_env
from nmpc_gym.envs.pendulum import InvertedPendulumEnv, InvertedPendulumVectorEnv
from nmpc_gym.envs.vanderpol import VanDerPolEnv, VanDerPolVectorEnv
from nmpc_gym.envs.vector import TrackingVectorEnv

__all__ = [
    "InvertedPendulumEnv",
    "InvertedPendulumVectorEnv",
    "TrackingEnv",
    "TrackingVectorEnv",
    "TwoLinkArmEnv",
    "TwoLinkArmVectorEnv",
    "VanDerPolEnv",
    "VanDerPolVectorEnv",
    "register_plant_env",
]
