"""SB3 on the native batched env: a ``VecEnv`` whose every step is one batched env step plus one batched
feature transform (no Python per env), and exactly what ``DummyVecEnv`` over ``RLEnvWrapper`` envs gives.

``RLVecEnv`` is to ``TrackingVectorEnv`` what ``RLEnvWrapper`` + ``DummyVecEnv`` are to single envs: the same
features (``FeatureTracker`` over all streams), the same training reward, actions in [-1, 1], SB3's
conventions (done envs reset in the same step, their last observation in ``infos[i]["terminal_observation"]``,
``"TimeLimit.truncated"``), and the same seeds (env i gets seed + i), so for one seed the two give the same
observations, rewards and dones, bit for bit (tests/test_vector.py).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from agents.rl.features import FEATURE_CLIP, Features
from agents.rl.residual import Residual
from agents.rl.reward import TrainingReward, policy_inputs
from nmpc_gym.envs.vector import TrackingVectorEnv


def _vec_env_base() -> type:
    from agents.rl.policy import sb3

    sb3()  # the install hint if SB3 is missing
    from stable_baselines3.common.vec_env import VecEnv

    return VecEnv


def make_rl_vec_env(
    env_id: str,
    n_envs: int,
    features: Features | None = None,
    reward: TrainingReward | None = None,
    residual: Residual | None = None,
    **env_kwargs: Any,
) -> Any:
    """``RLVecEnv`` over ``gym.make_vec(env_id, n_envs)`` (same-step autoreset, as SB3 expects), in a
    ``VecMonitor`` (episode returns and lengths, as ``make_vec_env``'s ``Monitor``); ``env_kwargs`` are the
    env's constructor arguments."""
    from stable_baselines3.common.vec_env import VecMonitor

    venv = gym.make_vec(
        env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", autoreset_mode="same_step", **env_kwargs
    )
    task = venv.unwrapped.task
    return VecMonitor(RLVecEnv(venv.unwrapped, features or Features.for_task(task), reward, residual))


class RLVecEnv(_vec_env_base()):  # type: ignore[misc]
    """SB3 ``VecEnv`` over a native batch (same-step autoreset): features, training reward, [-1, 1] actions.

    Args:
        venv: the batched env (``autoreset_mode="same_step"``).
        features: the policy's features (``Features.for_task(venv.task)`` by default).
        reward: the training reward (``agents.rl.reward.TrainingReward``; default: the env's own stage cost).
            With a tolerance bonus, its width is annealed by this env's own count of env steps (one per
            stream and step, as SB3's ``num_timesteps``).
        residual: the policy corrects a base controller (``agents.rl.residual``); None: it sets the input.
    """

    def __init__(
        self,
        venv: TrackingVectorEnv,
        features: Features,
        reward: TrainingReward | None = None,
        residual: Residual | None = None,
    ) -> None:
        if not isinstance(venv, TrackingVectorEnv):
            raise ValueError(f"venv must be a nmpc_gym TrackingVectorEnv, got {type(venv).__name__}")
        if venv.autoreset_mode != gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError(
                f"SB3 resets done envs in the same step: make the batch with autoreset_mode='same_step', "
                f"got {venv.autoreset_mode.value!r}"
            )
        reward = TrainingReward() if reward is None else reward
        if not isinstance(reward, TrainingReward):
            raise ValueError(f"reward must be an agents.rl.reward.TrainingReward, got {reward!r}")
        self.venv, self.task = venv, venv.task
        self.features, self.reward = features, reward
        self.tracker = features.tracker(self.task, venv.num_envs)
        n = features.dim(self.task)
        super().__init__(
            venv.num_envs,
            gym.spaces.Box(-FEATURE_CLIP, FEATURE_CLIP, (n,), np.float32),
            gym.spaces.Box(-1.0, 1.0, (self.task.nu,), np.float32),
        )
        self._u_prev = np.zeros((venv.num_envs, self.task.nu))
        self._actions: np.ndarray | None = None
        self._preview_shape = (self.task.preview + 1, self.task.ny)
        self.residual = residual.streams(self.task, venv.num_envs) if residual is not None else None
        self._obs: np.ndarray | None = None  # the last observation (the residual's base acts on it)
        self.num_timesteps = 0  # env steps taken (streams x steps): the tolerance's annealing clock

    def _features(self, obs: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        task = self.task
        return self.tracker.batch_features(
            obs[:, task.state_slice], obs[:, task.reference_slice].reshape(len(obs), *self._preview_shape), rows
        )

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        if any(o != self._options[0] for o in self._options):
            raise ValueError(
                f"a native batch resets every env with the same options; got different options per env: {self._options}"
            )
        options = self._options[0] or None
        obs, _ = self.venv.reset(seed=seeds, options=options)
        self._reset_seeds()
        self._reset_options()
        self.tracker.reset()
        self._u_prev[:] = 0.0
        if self.residual is not None:
            self.residual.reset()
        self._obs = obs
        return self._features(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        n, task = self.num_envs, self.task
        a = self.tracker.batch_action(np.asarray(self._actions, np.float64).reshape(n, task.nu))
        obs0 = self._obs
        u = policy_inputs(
            a, task.u_max, self.residual, obs0[:, task.state_slice], obs0[:, task.reference_slice][:, : task.ny]
        )
        obs, env_reward, terminated, truncated, infos = self.venv.step(u)
        done = terminated | truncated
        infos_out: list[dict[str, Any]] = [{} for _ in range(n)]
        self._obs = obs
        last = obs
        if done.any():
            rows = np.flatnonzero(done)
            last = obs.copy()
            last[rows] = np.stack(infos["final_obs"][rows])
        error = None
        if self.reward.tolerance is not None:  # after the step, on the ended episodes' last observations
            error = last[:, task.reference_slice][:, : task.ny] - last[:, task.state_slice][:, task.output_index]
        # -env_reward: the step's stage cost (infos hold the reset's where an env reset)
        reward = self.reward(-env_reward, u, self._u_prev, task.input_weights, error, self.num_timesteps)
        self._u_prev = u
        self.num_timesteps += n
        if not done.any():
            return self._features(obs), reward.astype(np.float32), done, infos_out
        features = self._features(last)  # the last step of the ended episodes too (their integral, then reset)
        for i in rows:
            infos_out[i] = {
                "terminal_observation": features[i].copy(),
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
            }
        self.tracker.reset(rows)
        self._u_prev[rows] = 0.0
        if self.residual is not None:
            self.residual.reset(rows)
        features[rows] = self._features(obs[rows], rows)
        return features, reward.astype(np.float32), done, infos_out

    def close(self) -> None:
        self.venv.close()

    def render(self, mode: str | None = None) -> Any:
        return self.venv.render()

    # SB3's per-env attribute access: one env object serves the whole batch
    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(
            f"set_attr({attr_name!r}): the envs of a native batch share their settings; make a new "
            "batch with the value instead"
        )

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        raise AttributeError(
            f"env_method({method_name!r}): a native batch has no per-env objects; call venv methods on RLVecEnv.venv"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
