"""Acting: a trained Stable-Baselines3 policy behind the Agent protocol, and its model files.

A model is a ``<algo>_<Env>.zip`` (SB3) with a ``.json`` of metadata next to it (features, training
references, hyperparameters, validation curve, seeds, versions), written by ``agents.rl.training``.
Model files are loaded with SB3's loader, which unpickles: load only the files shipped with this
package or files you trust.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import AgentBase
from agents.rl.features import Features, ObsNormalization
from agents.rl.residual import Residual
from agents.rl.reward import policy_inputs
from nmpc_gym.task import TrackingTask

ALGOS = ("sac", "td3", "ppo")
# the RL agents by name: a trained model family each, with its algorithm. "ppo_residual" corrects the PID
# baseline (agents.rl.residual); "ppo_dr" is trained with domain randomisation (agents.rl.config.DR_LEVERS: a
# constant input disturbance per episode, a short error/input history; the legacy v0 envs': the true plant's field)
RL_AGENTS = {"sac": "sac", "td3": "td3", "ppo": "ppo", "ppo_residual": "ppo", "ppo_dr": "ppo"}
MODEL_DIR = Path(__file__).resolve().parents[1] / "models"
UNTUNED = ("td3",)  # no shipped model: trained only with the starting hyperparameters, never tuned


def sb3():
    """(stable_baselines3, torch), imported on first use with an install hint."""
    try:
        import stable_baselines3
        import torch
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            'the RL agents need stable-baselines3 and torch: pip install "torch==2.13.0" "nmpc_gym[rl]"'
        ) from exc
    return stable_baselines3, torch


def algo_class(algo: str) -> type:
    if algo not in ALGOS:
        raise ValueError(f"unknown RL algorithm {algo!r}; valid: {list(ALGOS)}")
    lib, _ = sb3()
    return {"sac": lib.SAC, "td3": lib.TD3, "ppo": lib.PPO}[algo]


def model_stem(agent: str, env_id: str) -> str:
    return f"{agent}_{env_id.split('/')[-1]}"


def default_model_path(agent: str, env_id: str) -> Path:
    return MODEL_DIR / f"{model_stem(agent, env_id)}.zip"


def read_metadata(model_path: Path) -> dict[str, Any]:
    meta_path = Path(model_path).with_suffix(".json")
    if not meta_path.is_file():
        raise ValueError(f"{meta_path} is missing: RL models need the metadata written by scripts/train_rl.py")
    return json.loads(meta_path.read_text())


class RLAgent(AgentBase):
    """A trained SB3 policy behind the Agent protocol (deterministic actions from the observations).

    The adapter owns the feature tracker (error integral, previous action), the residual's base controller
    and the observation normalisation a model was trained with (all read from its metadata), and resets
    them with the episode.

    Args:
        task: the env's task; it must match the one the model was trained on.
        name: the agent, one of ``RL_AGENTS`` ("sac", "td3", "ppo", "ppo_residual", "ppo_dr").
        env_id: the env id (to find the packaged model and check the metadata).
        model_path: a model .zip with its .json metadata; default: the packaged model for the env.
    """

    def __init__(self, task: TrackingTask, name: str, env_id: str, model_path: str | Path | None = None) -> None:
        super().__init__(task)
        if name not in RL_AGENTS:
            raise ValueError(f"unknown RL agent {name!r}; valid: {list(RL_AGENTS)}")
        self.name, self.algo = name, RL_AGENTS[name]
        path = Path(model_path) if model_path is not None else default_model_path(name, env_id)
        if not path.is_file():
            hint = f" ({name.upper()} is untuned here: the project ships no {name} model)" if name in UNTUNED else ""
            import nmpc_gym

            if env_id not in nmpc_gym.ENV_IDS:  # an own plant: the script cannot import its module
                raise ValueError(
                    f"no {name} model for {env_id} at {path}: the project ships models for {list(nmpc_gym.ENV_IDS)} "
                    f"only; train one in the process that registers {env_id} with "
                    f"agents.rl.training.train({env_id!r}, replace(SHIPPED[{self.algo!r}]"
                    + (", residual=Residual()" if "residual" in name else "")
                    + (", **DR_LEVERS" if name.endswith("_dr") else "")
                    + ")) and pass its model_path"
                )
            raise ValueError(
                f"no {name} model for {env_id} at {path}{hint}; train one with: "
                f"python scripts/train_rl.py --env {env_id} --algo {self.algo}"
                + (" --residual pid" if "residual" in name else "")
                + (" --disturbance 0.15 --history 4" if name.endswith("_dr") else "")
                + (" --out agents/models" if model_path is None else "")
            )
        self.metadata = read_metadata(path)
        trained = self.metadata.get("agent", self.metadata.get("algo"))  # files before "agent": the algorithm
        if (
            self.metadata.get("env_id") != env_id
            or self.metadata.get("algo") != self.algo
            or (trained != name and model_path is None)
        ):
            raise ValueError(
                f"{path} was trained as {trained} ({self.metadata.get('algo')}) on "
                f"{self.metadata.get('env_id')}, not as {name} on {env_id}"
            )
        # files without "dt" were trained at the env's default period (built only for those files)
        trained_dt = self.metadata["dt"] if "dt" in self.metadata else gym.make(env_id).unwrapped.dt
        if abs(task.dt - trained_dt) > 1e-12:
            raise ValueError(
                f"{path} was trained at dt = {trained_dt} s; this env runs at dt = {task.dt} s (a policy "
                "is tied to its period: train one for it)"
            )
        self._setup(
            Features.from_json(self.metadata["features"]),
            Residual.from_json(self.metadata.get("residual")),
            ObsNormalization.from_json(self.metadata.get("obs_normalization")),
        )
        self.path = path
        self._load()

    def _setup(self, features: Features, residual: Residual | None, normalization: Any) -> None:
        self.features, self.tracker = features, features.tracker(self.task)
        self.residual = residual.streams(self.task) if residual is not None else None
        self.normalization = normalization  # None, an ObsNormalization, or a callable (a live VecNormalize's)

    @classmethod
    def from_model(
        cls,
        task: TrackingTask,
        algo: str,
        model: Any,
        features: Features,
        residual: Residual | None = None,
        normalization: Any = None,
    ) -> RLAgent:
        """An adapter around a live SB3 model (validation during training); not picklable."""
        agent = cls.__new__(cls)
        AgentBase.__init__(agent, task)
        agent.name, agent.algo, agent.metadata, agent.path = algo, algo, {}, None
        agent._setup(features, residual, normalization)
        agent.model, agent._torch = model, sb3()[1]
        return agent

    def _load(self) -> None:
        _, torch = sb3()
        torch.set_num_threads(1)
        self.model = algo_class(self.algo).load(str(self.path), device="cpu")  # unpickles: trusted files only
        self._torch = torch

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the torch policy; it is loaded again from ``path`` (process pools, Ray)."""
        if self.path is None:
            raise TypeError("an RLAgent made from a live model cannot be pickled; save the model first")
        state = self.__dict__.copy()
        del state["model"], state["_torch"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._load()

    def _reset(self) -> None:
        self.tracker.reset()
        if self.residual is not None:
            self.residual.reset()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        f = self.tracker.features(x, r_preview)[None]
        if self.normalization is not None:
            f = self.normalization(f)
        with self._torch.no_grad():  # the policy's deterministic action, as policy.predict, minus its overhead
            out = self.model.policy._predict(self._torch.as_tensor(f), deterministic=True).numpy()
        a = self.tracker.action(out.astype(np.float64).reshape(-1))
        return policy_inputs(a[None], self.u_max, self.residual, x[None], r_preview[:1])[0]
