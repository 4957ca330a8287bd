"""Plant definitions: one module per plant holds its params, compiled dynamics and everything else
the project knows about it (``Plant``). ``PLANTS`` lists the shipped ones."""

from nmpc_gym.plants.arm import ARM, ArmParams, arm_params_from_urdf, forward_kinematics, inverse_kinematics
from nmpc_gym.plants.arm_pinocchio import PinocchioArm, arm_urdf
from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.plants.pendulum import PENDULUM, PendulumParams
from nmpc_gym.plants.vanderpol import VANDERPOL, VanDerPolParams

PLANTS = (PENDULUM, VANDERPOL, ARM)

__all__ = [
    "ARM",
    "PENDULUM",
    "PLANTS",
    "VANDERPOL",
    "ArmParams",
    "PendulumParams",
    "PinocchioArm",
    "Plant",
    "PlantParams",
    "VanDerPolParams",
    "arm_params_from_urdf",
    "arm_urdf",
    "forward_kinematics",
    "inverse_kinematics",
]
