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
from agents.rl.features import Features
from nmpc_gym.envs.base import TrackingTask

ALGOS = ("sac", "td3", "ppo")
MODEL_DIR = Path(__file__).resolve().parents[1] / "models"
UNTUNED = ("td3", "ppo")  # no shipped model: trained only with the starting hyperparameters, never tuned


def sb3():
    """(stable_baselines3, torch), imported on first use with an install hint."""
    try:
        import stable_baselines3
        import torch
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('the RL agents need stable-baselines3 and torch: pip install "torch==2.13.0" '
                          '"nmpc_gym[rl]"') from exc
    return stable_baselines3, torch


def algo_class(algo: str) -> type:
    if algo not in ALGOS:
        raise ValueError(f"unknown RL algorithm {algo!r}; valid: {list(ALGOS)}")
    lib, _ = sb3()
    return {"sac": lib.SAC, "td3": lib.TD3, "ppo": lib.PPO}[algo]


def model_stem(algo: str, env_id: str) -> str:
    return f"{algo}_{env_id.split('/')[-1]}"


def default_model_path(algo: str, env_id: str) -> Path:
    return MODEL_DIR / f"{model_stem(algo, env_id)}.zip"


def read_metadata(model_path: Path) -> dict[str, Any]:
    meta_path = Path(model_path).with_suffix(".json")
    if not meta_path.is_file():
        raise ValueError(f"{meta_path} is missing: RL models need the metadata written by scripts/train_rl.py")
    return json.loads(meta_path.read_text())


class RLAgent(AgentBase):
    """A trained SB3 policy behind the Agent protocol (deterministic actions from the observations).

    The adapter owns the feature tracker (error integral, previous action) and resets it with the episode.

    Args:
        task: the env's task; it must match the one the model was trained on.
        algo: "sac", "td3" or "ppo".
        env_id: the env id (to find the packaged model and check the metadata).
        model_path: a model .zip with its .json metadata; default: the packaged model for the env.
    """

    def __init__(self, task: TrackingTask, algo: str, env_id: str, model_path: str | Path | None = None) -> None:
        super().__init__(task)
        if algo not in ALGOS:
            raise ValueError(f"unknown RL algorithm {algo!r}; valid: {list(ALGOS)}")
        self.name = algo
        path = Path(model_path) if model_path is not None else default_model_path(algo, env_id)
        if not path.is_file():
            hint = (f" ({algo.upper()} is untuned here: the project ships no {algo} model)" if algo in UNTUNED else "")
            raise ValueError(f"no {algo.upper()} model for {env_id} at {path}{hint}; train one with: "
                             f"python scripts/train_rl.py --env {env_id} --algo {algo}"
                             + (" --out agents/models" if model_path is None else ""))
        self.metadata = read_metadata(path)
        if self.metadata.get("env_id") != env_id or self.metadata.get("algo") != algo:
            raise ValueError(f"{path} was trained with {self.metadata.get('algo')} on {self.metadata.get('env_id')}, "
                             f"not {algo} on {env_id}")
        # files without "dt" were trained at the env's default period (built only for those files)
        trained_dt = self.metadata["dt"] if "dt" in self.metadata else gym.make(env_id).unwrapped.dt
        if abs(task.dt - trained_dt) > 1e-12:
            raise ValueError(f"{path} was trained at dt = {trained_dt} s; this env runs at dt = {task.dt} s (a policy "
                             "is tied to its period: train one for it)")
        self.features = Features.from_json(self.metadata["features"])
        self.tracker = self.features.tracker(task)
        self.path = path
        self._load()

    @classmethod
    def from_model(cls, task: TrackingTask, algo: str, model: Any, features: Features) -> RLAgent:
        """An adapter around a live SB3 model (validation during training); not picklable."""
        agent = cls.__new__(cls)
        AgentBase.__init__(agent, task)
        agent.name, agent.metadata, agent.features, agent.path = algo, {}, features, None
        agent.tracker = features.tracker(task)
        agent.model, agent._torch = model, sb3()[1]
        return agent

    def _load(self) -> None:
        _, torch = sb3()
        torch.set_num_threads(1)
        self.model = algo_class(self.name).load(str(self.path), device="cpu")  # unpickles: trusted files only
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

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        f = self._torch.as_tensor(self.tracker.features(x, r_preview)[None])
        with self._torch.no_grad():  # the policy's deterministic action, as policy.predict, minus its overhead
            a = self.model.policy._predict(f, deterministic=True).numpy()
        a = np.clip(a.astype(np.float64).reshape(-1), -1.0, 1.0)
        self.tracker.record(a)
        return a * self.u_max
