"""Plant-independent physics machinery: compiled RK4 integrators specialised per plant, the discrete-time
``Model``, and the Pinocchio arm. The plants themselves are defined in ``nmpc_gym.plants``."""

from nmpc_gym.dynamics.model import Model, check_integration
from nmpc_gym.dynamics.pinocchio_arm import PinocchioArm, arm_urdf, inertial_from_urdf

__all__ = ["Model", "PinocchioArm", "arm_urdf", "check_integration", "inertial_from_urdf"]
