"""Pure physics: parameter dataclasses, compiled closed-form dynamics and the Pinocchio arm."""

from nmpc_gym.dynamics.arm import (
    PinocchioArm,
    arm_params_from_urdf,
    arm_urdf,
    forward_kinematics,
    inverse_kinematics,
)
from nmpc_gym.dynamics.model import Model, check_integration
from nmpc_gym.dynamics.params import ArmParams, PendulumParams, PlantParams, VanDerPolParams

__all__ = [
    "ArmParams", "Model", "PendulumParams", "PinocchioArm", "PlantParams", "VanDerPolParams",
    "arm_params_from_urdf", "arm_urdf", "check_integration", "forward_kinematics", "inverse_kinematics",
]
