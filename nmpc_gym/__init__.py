"""nmpc_gym: nonlinear plants as Gymnasium reference-tracking tasks, for comparing nonlinear MPC and RL.

Importing the package registers the environments (Gymnasium 1.x has no plugin entry points)::

    import gymnasium as gym
    import nmpc_gym  # noqa: F401
    env = gym.make("nmpc_gym/TwoLinkArm-v0", reference="irregular")

``ENV_IDS`` are the newest version of every plant; ``OLD_ENV_IDS`` stay registered, unchanged.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

# The newest version of every plant: the defaults of the harness, the studies and the pages
ENV_IDS = ("nmpc_gym/InvertedPendulum-v0", "nmpc_gym/VanDerPol-v1", "nmpc_gym/TwoLinkArm-v0")
# Older versions, registered unchanged for the recorded runs, shipped models and regression data that use them
OLD_ENV_IDS = ("nmpc_gym/VanDerPol-v0",)
# The rig ids: the task on a rig drawn per episode from documented ranges (nmpc_gym.realism, docs/sim_to_real.md)
RIG_IDS = ("nmpc_gym/InvertedPendulumRig-v0", "nmpc_gym/TwoLinkArmRig-v0")
IDEAL_OF = {
    "nmpc_gym/InvertedPendulumRig-v0": "nmpc_gym/InvertedPendulum-v0",
    "nmpc_gym/TwoLinkArmRig-v0": "nmpc_gym/TwoLinkArm-v0",
}
# id: (env class, batched env class, default keyword arguments)
_REGISTRATIONS: dict[str, tuple[str, str, dict[str, str | int]]] = {
    "nmpc_gym/InvertedPendulum-v0": ("pendulum:InvertedPendulumEnv", "pendulum:InvertedPendulumVectorEnv", {}),
    "nmpc_gym/VanDerPol-v0": ("vanderpol:VanDerPolEnv", "vanderpol:VanDerPolVectorEnv", {}),
    # v1: a 1 s preview (100 samples at dt 0.01 s), covering the longest recommended horizon (docs/horizons.md)
    "nmpc_gym/VanDerPol-v1": ("vanderpol:VanDerPolEnv", "vanderpol:VanDerPolVectorEnv", {"preview": 100}),
    "nmpc_gym/TwoLinkArm-v0": ("arm:TwoLinkArmEnv", "arm:TwoLinkArmVectorEnv", {}),
    "nmpc_gym/InvertedPendulumRig-v0": (
        "pendulum:InvertedPendulumEnv", "pendulum:InvertedPendulumVectorEnv", {"realism": "rig"}
    ),
    "nmpc_gym/TwoLinkArmRig-v0": ("arm:TwoLinkArmEnv", "arm:TwoLinkArmVectorEnv", {"realism": "rig"}),
}  # fmt: skip

for _id, (_entry, _vector_entry, _kwargs) in _REGISTRATIONS.items():
    if _id not in registry:
        # Episode length is the env's own ``duration`` (the reference is tabulated for it), so no TimeLimit.
        # gym.make_vec(id, num_envs=N) builds the native batch (nmpc_gym.envs.vector.TrackingVectorEnv).
        register(
            id=_id,
            entry_point=f"nmpc_gym.envs.{_entry}",
            vector_entry_point=f"nmpc_gym.envs.{_vector_entry}",
            max_episode_steps=None,
            kwargs=_kwargs,
        )


def register_plant_env(env_id: str, plant) -> None:
    """Register an env for your own ``nmpc_gym.plants.Plant`` (see the README, "Adding your own plant")."""
    from nmpc_gym.envs.base import register_plant_env as _register

    _register(env_id, plant)


__all__ = ["ENV_IDS", "OLD_ENV_IDS", "IDEAL_OF", "RIG_IDS", "__version__", "register_plant_env"]
