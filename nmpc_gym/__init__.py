"""nmpc_gym: nonlinear plants as Gymnasium reference-tracking tasks, for comparing nonlinear MPC and RL.

Importing the package registers the environments (Gymnasium 1.x has no plugin entry points)::

    import gymnasium as gym
    import nmpc_gym  # noqa: F401
    env = gym.make("nmpc_gym/TwoLinkArm-v0", reference="irregular")
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_IDS = ("nmpc_gym/InvertedPendulum-v0", "nmpc_gym/VanDerPol-v0", "nmpc_gym/TwoLinkArm-v0")
_ENTRY_POINTS = (
    "nmpc_gym.envs.pendulum:InvertedPendulumEnv",
    "nmpc_gym.envs.vanderpol:VanDerPolEnv",
    "nmpc_gym.envs.arm:TwoLinkArmEnv",
)
_VECTOR_ENTRY_POINTS = (
    "nmpc_gym.envs.pendulum:InvertedPendulumVectorEnv",
    "nmpc_gym.envs.vanderpol:VanDerPolVectorEnv",
    "nmpc_gym.envs.arm:TwoLinkArmVectorEnv",
)

for _id, _entry, _vector_entry in zip(ENV_IDS, _ENTRY_POINTS, _VECTOR_ENTRY_POINTS, strict=True):
    if _id not in registry:
        # Episode length is the env's own ``duration`` (the reference is tabulated for it), so no TimeLimit.
        # gym.make_vec(id, num_envs=N) builds the native batch (nmpc_gym.envs.vector.TrackingVectorEnv).
        register(id=_id, entry_point=_entry, vector_entry_point=_vector_entry, max_episode_steps=None)


def register_plant_env(env_id: str, plant) -> None:
    """Register an env for your own ``nmpc_gym.plants.Plant`` (see the README, "Adding your own plant")."""
    from nmpc_gym.envs.base import register_plant_env as _register

    _register(env_id, plant)


__all__ = ["ENV_IDS", "__version__", "register_plant_env"]
