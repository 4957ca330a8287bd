"""Stable-Baselines3 baseline: the observation/action transform, the Agent adapter and model files.

RL policies see a scaled, compact version of the env observation (the MPC agents see the same raw
observation): the state divided by per-plant scales and the previewed tracking errors r(t + j dt) - y(t)
at a few look-ahead steps, clipped to +-10; actions are in [-1, 1] and scaled to the input limits.
The transform is saved with each model (a JSON file next to the .zip) and re-applied by the adapter.

Model files are loaded with SB3's loader, which unpickles: load only the files shipped with this
package or files you trust.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import AgentBase
from nmpc_gym.envs.base import TrackingTask

ALGOS = ("sac", "td3", "ppo")
MODEL_DIR = Path(__file__).resolve().parent / "models"
PREVIEW_STEPS = (0, 1, 2, 4, 8, 16, 32)  # look-ahead samples of the error features
FEATURE_CLIP = 10.0


def _sb3():
    try:
        import stable_baselines3
        import torch
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('the RL agents need stable-baselines3 and torch: pip install "torch==2.13.0" '
                          '"nmpc_gym[rl]"') from exc
    return stable_baselines3, torch


@dataclass(frozen=True)
class Features:
    """The observation transform of the RL agents (saved with every model)."""

    state_scale: tuple[float, ...]
    error_scale: float
    preview_steps: tuple[int, ...]

    @classmethod
    def for_task(cls, task: TrackingTask) -> Features:
        steps = tuple(j for j in PREVIEW_STEPS if j <= task.preview)
        return cls(tuple(task.plant.rl_state_scale), float(task.plant.rl_error_scale), steps)

    def dim(self, task: TrackingTask) -> int:
        return task.nx + len(self.preview_steps) * task.ny

    def __call__(self, x: np.ndarray, r_preview: np.ndarray, task: TrackingTask) -> np.ndarray:
        """Features of a split observation (state x, reference preview r_preview)."""
        e = (r_preview[list(self.preview_steps)] - x[task.output_index]) / self.error_scale
        f = np.concatenate([x / np.asarray(self.state_scale), e.reshape(-1)])
        return np.clip(f, -FEATURE_CLIP, FEATURE_CLIP).astype(np.float32)


TRAIN_COST_CLIP = 10.0  # training reward = -min(stage cost, this): a bounded critic target


class RLEnvWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env as the RL algorithms see it: Features observations and actions in [-1, 1].

    With ``cost_clip`` the reward is ``-min(stage cost, cost_clip)``: early in training the arm and the
    pendulum spin and their costs reach thousands per step, which wrecks the critic; below the clip
    (the whole region near the reference) the objective is unchanged. ``info["stage_cost"]`` keeps the
    env's own cost, and evaluation always uses the env's reward.
    """

    def __init__(self, env: gym.Env, features: Features, cost_clip: float | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, features=features, cost_clip=cost_clip)
        gym.Wrapper.__init__(self, env)
        self.cost_clip = cost_clip
        self.task: TrackingTask = env.unwrapped.task
        self.features = features
        n = features.dim(self.task)
        self.observation_space = gym.spaces.Box(-FEATURE_CLIP, FEATURE_CLIP, (n,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.nu,), np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self.features(*self.task.split(obs), self.task), info

    def step(self, action):
        u = np.clip(np.asarray(action, np.float64), -1.0, 1.0) * self.task.u_max
        obs, reward, terminated, truncated, info = self.env.step(u)
        if self.cost_clip is not None:
            reward = -min(info["stage_cost"], self.cost_clip)
        return self.features(*self.task.split(obs), self.task), reward, terminated, truncated, info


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
    """A trained SB3 policy behind the Agent protocol (deterministic actions).

    Args:
        task: the env's task; it must match the one the model was trained on.
        algo: "sac", "td3" or "ppo".
        model_path: a model .zip with its .json metadata; default: the packaged model for the env.
        env_id: the env id (to find the packaged model and check the metadata).
    """

    def __init__(self, task: TrackingTask, algo: str, env_id: str, model_path: str | Path | None = None) -> None:
        super().__init__(task)
        if algo not in ALGOS:
            raise ValueError(f"unknown RL algorithm {algo!r}; valid: {list(ALGOS)}")
        self.name = algo
        path = Path(model_path) if model_path is not None else default_model_path(algo, env_id)
        if not path.is_file():
            raise ValueError(f"no {algo.upper()} model for {env_id} at {path}; train one with: "
                             f"python scripts/train_rl.py --env {env_id} --algo {algo}"
                             + (" --out agents/models" if model_path is None else ""))
        self.metadata = read_metadata(path)
        if self.metadata.get("env_id") != env_id or self.metadata.get("algo") != algo:
            raise ValueError(f"{path} was trained with {self.metadata.get('algo')} on {self.metadata.get('env_id')}, "
                             f"not {algo} on {env_id}")
        self.features = Features(**{k: tuple(v) if isinstance(v, list) else v
                                    for k, v in self.metadata["features"].items()})
        if task.preview < max(self.features.preview_steps):
            raise ValueError(f"this model needs preview >= {max(self.features.preview_steps)}, got {task.preview}")
        self.path = path
        self._load()

    def _load(self) -> None:
        sb3, torch = _sb3()
        torch.set_num_threads(1)
        cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[self.name]
        self.model = cls.load(str(self.path), device="cpu")  # unpickles: trusted files only (module docstring)
        self._torch = torch

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the torch policy; it is loaded again from ``path`` (process pools, Ray)."""
        state = self.__dict__.copy()
        del state["model"], state["_torch"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._load()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        f = self._torch.as_tensor(self.features(x, r_preview, self.task)[None])
        with self._torch.no_grad():  # the policy's deterministic action, as policy.predict, minus its overhead
            a = self.model.policy._predict(f, deterministic=True).numpy()
        return np.clip(a.astype(np.float64).reshape(-1), -1.0, 1.0) * self.u_max


# -- training ----------------------------------------------------------------------------------------
# Hyperparameters, per algorithm and env, in one place. Starting point: rl-zoo3's tuned Pendulum-v1
# values (SAC: lr 1e-3; TD3: lr 1e-3, gamma 0.98, normal noise 0.1; PPO: gamma 0.9, n_steps 1024,
# gae_lambda 0.95, lr 1e-3, use_sde) with smaller networks (2 x 64) for speed on 2 CPU cores.
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "sac": {"learning_rate": 1e-3, "buffer_size": 200_000, "learning_starts": 1_000, "batch_size": 256,
            "gamma": 0.98, "tau": 0.02, "train_freq": 1, "gradient_steps": 1,
            "policy_kwargs": {"net_arch": [64, 64]}},
    "td3": {"learning_rate": 1e-3, "buffer_size": 200_000, "learning_starts": 1_000, "batch_size": 256,
            "gamma": 0.98, "train_freq": 1, "gradient_steps": 1, "policy_kwargs": {"net_arch": [64, 64]}},
    "ppo": {"learning_rate": 1e-3, "n_steps": 1024, "batch_size": 64, "gamma": 0.9, "gae_lambda": 0.95,
            "n_epochs": 10, "ent_coef": 0.0, "clip_range": 0.2, "use_sde": True, "sde_sample_freq": 4,
            "policy_kwargs": {"net_arch": [64, 64]}},
}
DEFAULT_STEPS = {"nmpc_gym/InvertedPendulum-v0": 80_000, "nmpc_gym/VanDerPol-v0": 80_000,
                 "nmpc_gym/TwoLinkArm-v0": 80_000}
EVAL_REFERENCES = ("step", "sine", "irregular", "random")


def make_training_env(env_id: str, reference: str = "random",
                      cost_clip: float | None = TRAIN_COST_CLIP) -> RLEnvWrapper:
    env = gym.make(env_id, reference=reference)
    return RLEnvWrapper(env, Features.for_task(env.unwrapped.task), cost_clip)


def train(env_id: str, *, algo: str = "sac", steps: int | None = None, seed: int = 0, n_envs: int = 1,
          out: Path = Path("runs/train"), eval_freq: int = 10_000, checkpoint_freq: int = 10_000,
          tensorboard: Path | None = None, progress_bar: bool = False, threads: int = 1) -> dict[str, Any]:
    """Train an SB3 agent on an nmpc_gym env; writes ``<algo>_<Env>.zip`` and ``.json`` into ``out``.

    The model is evaluated every ``eval_freq`` steps on fixed references (``EVAL_REFERENCES``, one
    episode each), checkpointed every ``checkpoint_freq`` steps and, on KeyboardInterrupt, saved as
    ``<stem>_interrupted.zip``. Returns the metadata (also in the .json).
    """
    import nmpc_gym

    if env_id not in nmpc_gym.ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; valid: {list(nmpc_gym.ENV_IDS)}")
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {list(ALGOS)}")
    steps = DEFAULT_STEPS[env_id] if steps is None else steps
    for name, v in (("steps", steps), ("n_envs", n_envs), ("eval_freq", eval_freq),
                    ("checkpoint_freq", checkpoint_freq), ("threads", threads)):
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    sb3, torch = _sb3()
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = model_stem(algo, env_id)
    features = Features.for_task(gym.make(env_id).unwrapped.task)
    venv = make_vec_env(lambda: make_training_env(env_id), n_envs=n_envs, seed=seed)
    eval_env = DummyVecEnv([lambda r=r: Monitor(make_training_env(env_id, reference=r, cost_clip=None))
                            for r in EVAL_REFERENCES])  # the env's own reward
    eval_env.seed(seed + 10_000)
    hp = copy.deepcopy(HYPERPARAMS[algo])  # SB3 edits policy_kwargs in place
    cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[algo]
    if algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        nu = venv.action_space.shape[0]
        hp["action_noise"] = NormalActionNoise(np.zeros(nu), 0.1 * np.ones(nu))
    model = cls("MlpPolicy", venv, seed=seed, verbose=0, device="cpu",
                tensorboard_log=str(tensorboard) if tensorboard else None, **hp)
    eval_cb = EvalCallback(eval_env, n_eval_episodes=len(EVAL_REFERENCES), eval_freq=max(eval_freq // n_envs, 1),
                           log_path=str(out / f"{stem}_eval"), best_model_save_path=None, deterministic=True,
                           verbose=0)
    ckpt_cb = CheckpointCallback(save_freq=max(checkpoint_freq // n_envs, 1), save_path=str(out / f"{stem}_ckpt"),
                                 name_prefix=stem)
    t0 = time.perf_counter()
    interrupted = False
    try:
        model.learn(total_timesteps=steps, callback=[eval_cb, ckpt_cb], progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    done = int(model.num_timesteps)
    path = out / (f"{stem}_interrupted.zip" if interrupted else f"{stem}.zip")
    model.save(str(path))
    from nmpc_gym.evaluation.provenance import git_commit, versions

    meta = {"algo": algo, "env_id": env_id, "steps": done, "requested_steps": steps, "seed": seed, "n_envs": n_envs,
            "threads": threads, "train_cost_clip": TRAIN_COST_CLIP,
            "hyperparameters": {k: v for k, v in hp.items() if k != "action_noise"},
            "features": asdict(features),
            "train_wall_s": wall, "steps_per_s": done / wall if wall > 0 else None, "interrupted": interrupted,
            "eval_references": list(EVAL_REFERENCES), "eval_timesteps": [int(t) for t in eval_cb.evaluations_timesteps],
            "eval_mean_reward": [float(np.mean(r)) for r in eval_cb.evaluations_results],
            "versions": versions(), "git": git_commit()}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    meta["model_path"] = str(path)
    return meta


def learning_curve_figure(model_paths: list[Path], out: Path) -> Path:
    """Mean evaluation return vs training steps for models' metadata, one line each (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for path in model_paths:
        meta = read_metadata(Path(path))
        ax.plot(meta["eval_timesteps"], meta["eval_mean_reward"], marker="o", ms=3,
                label=f"{meta['algo']} {meta['env_id'].split('/')[-1]} ({meta['train_wall_s']:.0f} s)")
    ax.set_xlabel("training steps")
    ax.set_ylabel("mean eval return (step, sine, irregular, random)")
    ax.set_yscale("symlog")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)
