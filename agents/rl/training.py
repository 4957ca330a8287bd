"""Training: the env as the RL algorithms see it, hyperparameters, validation and the training loop.

A model trains on a mixture of every named reference family of its plant (``training_mixture``) and is
chosen on *validation* episodes: members of the families drawn with seeds >= VALIDATION_SEED, never the
evaluation's seeds 0-99 or the fixed references. The validation score is the geometric mean over those
episodes of RMSE(agent) / RMSE(PID) (worst output, after the 0.5 s transient): below 1 the policy beats
PID on average, and the model written as ``<algo>_<Env>.zip`` is the checkpoint with the lowest score.
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.rl.features import FEATURE_CLIP, Features
from agents.rl.policy import ALGOS, RLAgent, algo_class, model_stem, read_metadata, sb3
from nmpc_gym.envs.base import TrackingTask
from nmpc_gym.references import BASE_REFERENCES, FAMILIES

TRAIN_COST_CLIP = 10.0  # training reward = -min(stage cost, this): a bounded critic target
REWARDS = ("env", "rate")  # the training reward: the env's stage cost, or with the input rate penalised instead
VEC_ENVS = ("native", "dummy")  # how train() batches its n_envs envs (see train)
RATE_WEIGHT = 10.0  # "rate": the weight on (u - u_prev)^2, times the env's input weights
VALIDATION_SEED = 10_000  # validation episodes use seeds VALIDATION_SEED, VALIDATION_SEED + 1, ...
VALIDATION_EPISODES = 2  # per family
DIVERGED_RATIO = 100.0  # the RMSE ratio a diverged validation episode counts as

# Hyperparameters, per algorithm, in one place. Starting point: rl-zoo3's tuned Pendulum-v1 values
# (SAC: lr 1e-3; TD3: lr 1e-3, gamma 0.98, normal noise 0.1; PPO: gamma 0.9, n_steps 1024, gae_lambda
# 0.95, lr 1e-3, use_sde) with smaller networks for speed on 2 CPU cores. SAC's gamma, learning rate,
# width, tau and entropy target are the best of the recorded Optuna search (docs/rl_tuning.md: 6 trials
# of 30k steps on Van der Pol). TD3 and PPO are untuned.
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "sac": {"learning_rate": 1.8e-3, "buffer_size": 300_000, "learning_starts": 1_000, "batch_size": 256,
            "gamma": 0.99, "tau": 0.02, "train_freq": 1, "gradient_steps": 1,
            "policy_kwargs": {"net_arch": [128, 128]}},
    "td3": {"learning_rate": 1e-3, "buffer_size": 200_000, "learning_starts": 1_000, "batch_size": 256,
            "gamma": 0.98, "train_freq": 1, "gradient_steps": 1, "policy_kwargs": {"net_arch": [64, 64]}},
    "ppo": {"learning_rate": 1e-3, "n_steps": 1024, "batch_size": 64, "gamma": 0.9, "gae_lambda": 0.95,
            "n_epochs": 10, "ent_coef": 0.0, "clip_range": 0.2, "use_sde": True, "sde_sample_freq": 4,
            "policy_kwargs": {"net_arch": [64, 64]}},
}
SAC_ENTROPY_PER_INPUT = -2.0  # SAC's target entropy is this x the number of inputs (SB3's "auto": -1 x)
DEFAULT_STEPS = 240_000  # about 28 min per model at 140 steps/s on one core (two trainings side by side)


class RLEnvWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env as the RL algorithms see it: feature observations and actions in [-1, 1].

    The wrapper owns a feature tracker (error integral, previous action) and resets it with the episode,
    exactly as the agent adapter does, so training and acting see the same features. ``reward="rate"``
    trains on ``Q (y - r)^2 + RATE_WEIGHT R (u - u_prev)^2`` instead of the env's ``Q (y - r)^2 + R u^2``:
    the env's input penalty makes a steady offset optimal where holding the output needs torque (the arm
    against gravity: about 9 % of its step), the rate penalty (as the MPC agents' move suppression) does
    not. With ``cost_clip``
    the reward is ``-min(stage cost, cost_clip)``: early in training the arm and the pendulum spin and
    their costs reach thousands per step, which wrecks the critic; below the clip (the whole region near
    the reference) the objective is unchanged. ``info["stage_cost"]`` keeps the env's own cost.
    """

    def __init__(self, env: gym.Env, features: Features, cost_clip: float | None = None,
                 reward: str = "env") -> None:
        gym.utils.RecordConstructorArgs.__init__(self, features=features, cost_clip=cost_clip, reward=reward)
        gym.Wrapper.__init__(self, env)
        if reward not in REWARDS:
            raise ValueError(f"unknown training reward {reward!r}; valid: {list(REWARDS)}")
        self.cost_clip, self.reward = cost_clip, reward
        self.task: TrackingTask = env.unwrapped.task
        self.features = features
        self.tracker = features.tracker(self.task)
        n = features.dim(self.task)
        self.observation_space = gym.spaces.Box(-FEATURE_CLIP, FEATURE_CLIP, (n,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.nu,), np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.tracker.reset()
        self._u_prev = np.zeros(self.task.nu)
        return self.tracker.features(*self.task.split(obs)), info

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64).reshape(-1), -1.0, 1.0)
        self.tracker.record(a)
        u = a * self.task.u_max
        obs, reward, terminated, truncated, info = self.env.step(u)
        cost = info["stage_cost"]
        if self.reward == "rate":  # the input-rate penalty of the MPC agents instead of the input-size one
            w = self.task.input_weights
            cost = cost - float(np.sum(w * u ** 2)) + RATE_WEIGHT * float(np.sum(w * (u - self._u_prev) ** 2))
        self._u_prev = u
        if self.cost_clip is not None or self.reward != "env":
            reward = -min(cost, self.cost_clip if self.cost_clip is not None else np.inf)
        return self.tracker.features(*self.task.split(obs)), reward, terminated, truncated, info


def training_mixture(env_id: str) -> dict[str, float]:
    """The families (random twice as often) and the plant's own paths (the arm's circle and figure8); the
    fixed members and the chirp are held out (the chirp tests generalisation to unseen frequencies)."""
    env = gym.make(env_id)
    mixture = {name: (2.0 if name == "random" else 1.0) for name in FAMILIES}
    mixture.update({name: 0.5 for name in env.unwrapped.reference_names if name not in BASE_REFERENCES})
    return mixture


def make_training_env(env_id: str, reference: Any = None, cost_clip: float | None = TRAIN_COST_CLIP,
                      features: Features | None = None, reward: str = "env", **env_kwargs: Any) -> RLEnvWrapper:
    """The wrapped training env (default reference: ``training_mixture(env_id)``)."""
    env = gym.make(env_id, reference=training_mixture(env_id) if reference is None else reference, **env_kwargs)
    return RLEnvWrapper(env, features or Features.for_task(env.unwrapped.task), cost_clip, reward)


class Validator:
    """Scores a policy on the validation episodes against PID (see the module docstring)."""

    def __init__(self, env_id: str, references: tuple[str, ...] = FAMILIES,
                 episodes: int = VALIDATION_EPISODES) -> None:
        import agents
        from nmpc_gym.evaluation.episode import rollout
        from nmpc_gym.evaluation.metrics import episode_metrics

        self._rollout, self._metrics = rollout, episode_metrics
        self.cases = [(ref, VALIDATION_SEED + i) for ref in references for i in range(episodes)]
        self.envs = {ref: gym.make(env_id, reference=ref) for ref in references}
        self.task = self.envs[references[0]].unwrapped.task
        pid = agents.make("pid", self.envs[references[0]])
        cases = [(case, self._rmse(pid, *case)[0]) for case in self.cases]
        self.cases = [case for case, rmse in cases if np.isfinite(rmse) and rmse > 0]  # a score needs PID's RMSE
        self.pid_rmse = [rmse for _, rmse in cases if np.isfinite(rmse) and rmse > 0]
        if not self.cases:
            raise ValueError(f"no validation episode of {env_id} gives PID a finite RMSE after the transient")

    def _rmse(self, agent: Any, ref: str, seed: int) -> tuple[float, bool]:
        m = self._metrics(self._rollout(self.envs[ref], agent, seed=seed), step=False)
        return m["rmse_worst"], m["diverged"]

    def score(self, agent: Any) -> float:
        logs = []
        for (ref, seed), pid in zip(self.cases, self.pid_rmse, strict=True):
            rmse, diverged = self._rmse(agent, ref, seed)
            ratio = DIVERGED_RATIO if diverged or not np.isfinite(rmse) else rmse / max(pid, 1e-9)
            logs.append(np.log(min(ratio, DIVERGED_RATIO)))
        return float(np.exp(np.mean(logs)))


def _validation_callback(validator: Validator, algo: str, features: Features, eval_freq: int, best_path: Path,
                         log: list[tuple[int, float]]) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class ValidationCallback(BaseCallback):
        """Every ``eval_freq`` steps: validation score, and the best model saved to ``best_path``."""

        def __init__(self) -> None:
            super().__init__()
            self.best = np.inf

        def _on_step(self) -> bool:
            if self.num_timesteps % eval_freq < self.training_env.num_envs:
                agent = RLAgent.from_model(validator.task, algo, self.model, features)
                s = validator.score(agent)
                log.append((int(self.num_timesteps), s))
                if s < self.best:
                    self.best = s
                    self.model.save(str(best_path))
            return True

    return ValidationCallback()


def train(env_id: str, *, algo: str = "sac", steps: int | None = None, seed: int = 0, n_envs: int = 1,
          out: Path = Path("runs/train"), eval_freq: int = 10_000, checkpoint_freq: int = 50_000,
          tensorboard: Path | None = None, progress_bar: bool = False, threads: int = 1,
          hyperparameters: dict[str, Any] | None = None, randomize: dict[str, tuple[float, float]] | None = None,
          name: str | None = None, reward: str = "env", vec_env: str = "native") -> dict[str, Any]:
    """Train an SB3 agent on an nmpc_gym env (or your own plant's registered id); writes ``<name>.zip`` and
    ``.json`` into ``out``.

    Args:
        hyperparameters: overrides of ``HYPERPARAMS[algo]`` (the tuner's trials).
        randomize: domain randomisation of the true plant during training (the env's ``randomize``).
        name: file stem (default ``<algo>_<Env>``).
        reward: the training reward, "env" or "rate" (``RLEnvWrapper``).
        vec_env: "native": the ``n_envs`` envs are one native batch (``agents.rl.vec_env.RLVecEnv``; the arm
            steps its compiled closed form there, which matches Pinocchio to 1e-9); "dummy": SB3's
            ``DummyVecEnv`` over single envs (Python per env; the arm steps Pinocchio). For the same seed both
            give the same observations and rewards (bit for bit where the dynamics are the same).

    The policy is validated every ``eval_freq`` steps (``Validator``), checkpointed every
    ``checkpoint_freq`` steps and, on KeyboardInterrupt, saved as ``<stem>_interrupted.zip``. The written
    model is the best validated one. Returns the metadata (also in the .json).
    """
    check_env_id(env_id)
    if vec_env not in VEC_ENVS:
        raise ValueError(f"unknown vec_env {vec_env!r}; valid: {list(VEC_ENVS)}")
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {list(ALGOS)}")
    steps = DEFAULT_STEPS if steps is None else steps
    for key, v in (("steps", steps), ("n_envs", n_envs), ("eval_freq", eval_freq),
                   ("checkpoint_freq", checkpoint_freq), ("threads", threads)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{key} must be an integer >= 1, got {v!r}")
    valid = set(HYPERPARAMS[algo]) | ({"target_entropy"} if algo == "sac" else set())
    unknown = sorted(set(hyperparameters or {}) - valid)
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown} for {algo}; valid: {sorted(valid)}")
    _, torch = sb3()
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = name or model_stem(algo, env_id)
    env_kwargs = {"randomize": randomize} if randomize else {}
    mixture = training_mixture(env_id)
    features = Features.for_task(gym.make(env_id).unwrapped.task)
    if reward not in REWARDS:
        raise ValueError(f"unknown training reward {reward!r}; valid: {list(REWARDS)}")
    if vec_env == "native":
        from agents.rl.vec_env import make_rl_vec_env

        venv = make_rl_vec_env(env_id, n_envs, features, TRAIN_COST_CLIP, reward, reference=mixture, **env_kwargs)
        venv.seed(seed)
    else:
        venv = make_vec_env(lambda: make_training_env(env_id, features=features, reward=reward, **env_kwargs),
                            n_envs=n_envs, seed=seed)
    hp = copy.deepcopy(HYPERPARAMS[algo])  # SB3 edits policy_kwargs in place
    if algo == "sac":
        hp["target_entropy"] = SAC_ENTROPY_PER_INPUT * venv.action_space.shape[0]
    hp.update(copy.deepcopy(hyperparameters or {}))
    if algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        nu = venv.action_space.shape[0]
        hp["action_noise"] = NormalActionNoise(np.zeros(nu), 0.1 * np.ones(nu))
    model = algo_class(algo)("MlpPolicy", venv, seed=seed, verbose=0, device="cpu",
                             tensorboard_log=str(tensorboard) if tensorboard else None, **hp)
    validator = Validator(env_id)
    log: list[tuple[int, float]] = []
    best_path = out / f"{stem}_best.zip"
    callbacks = [_validation_callback(validator, algo, features, eval_freq, best_path, log),
                 CheckpointCallback(save_freq=max(checkpoint_freq // n_envs, 1), save_path=str(out / f"{stem}_ckpt"),
                                    name_prefix=stem)]
    t0 = time.perf_counter()
    interrupted = False
    try:
        model.learn(total_timesteps=steps, callback=callbacks, progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    done = int(model.num_timesteps)
    path = out / (f"{stem}_interrupted.zip" if interrupted else f"{stem}.zip")
    if not log or log[-1][0] != done:  # validate the final policy too
        log.append((done, validator.score(RLAgent.from_model(validator.task, algo, model, features))))
        if log[-1][1] <= min(s for _, s in log):
            model.save(str(best_path))
    if not best_path.is_file():  # every score was NaN: keep the final policy
        model.save(str(best_path))
    best_step, best_score = min(log, key=lambda p: p[1])
    shutil.move(str(best_path), str(path))
    from nmpc_gym.evaluation.provenance import git_commit, versions

    meta = {"algo": algo, "env_id": env_id, "name": stem, "steps": done, "requested_steps": steps, "seed": seed,
            "n_envs": n_envs, "vec_env": vec_env, "threads": threads, "train_cost_clip": TRAIN_COST_CLIP,
            "train_reward": reward,
            "rate_weight": RATE_WEIGHT if reward == "rate" else None,
            "hyperparameters": {k: v for k, v in hp.items() if k != "action_noise"},
            "features": asdict(features), "dt": features_task_dt(env_id), "training_references": mixture,
            "randomize": randomize,
            "train_wall_s": wall, "steps_per_s": done / wall if wall > 0 else None, "interrupted": interrupted,
            "validation": {"references": list(FAMILIES), "seeds": sorted({s for _, s in validator.cases}),
                           "score": "geometric mean of RMSE(agent) / RMSE(PID), worst output, after 0.5 s",
                           "pid_rmse": validator.pid_rmse},
            "validation_timesteps": [t for t, _ in log], "validation_score": [s for _, s in log],
            "chosen_step": best_step, "chosen_score": best_score,
            "versions": versions(), "git": git_commit()}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    meta["model_path"] = str(path)
    return meta


def check_env_id(env_id: str) -> None:
    """A registered id whose env is a nmpc_gym tracking env (the shipped ones or your own plant's)."""
    import nmpc_gym
    from nmpc_gym.envs.base import TrackingEnv

    if env_id not in gym.registry:
        raise ValueError(f"unknown env {env_id!r}; valid: {list(nmpc_gym.ENV_IDS)} or an id registered with "
                         "nmpc_gym.register_plant_env")
    if not isinstance(gym.make(env_id).unwrapped, TrackingEnv):
        raise ValueError(f"{env_id!r} is not a nmpc_gym tracking env; valid: {list(nmpc_gym.ENV_IDS)} or an id "
                         "registered with nmpc_gym.register_plant_env")


def features_task_dt(env_id: str) -> float:
    """The control period a model is trained at (the env's default): the integral feature's gain uses it."""
    return float(gym.make(env_id).unwrapped.dt)


def training_cost(meta: dict[str, Any]) -> str:
    """'250k steps, 1420 s, 1 thread' from a model's metadata (the summary's training-cost column)."""
    return (f"{meta['steps'] / 1000:.0f}k steps, {meta['train_wall_s']:.0f} s, {meta.get('threads', 1)} "
            f"thread{'s' if meta.get('threads', 1) != 1 else ''}")


def learning_curve_figure(model_paths: list[Path], out: Path) -> Path:
    """Validation score vs training steps for models' metadata, one line each (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    refs = set()
    for path in model_paths:
        meta = read_metadata(Path(path))
        if "validation_score" not in meta:
            continue
        refs.update(meta["validation"]["references"])
        line, = ax.plot(meta["validation_timesteps"], meta["validation_score"], marker="o", ms=3,
                        label=f"{meta['name']} ({meta['train_wall_s'] / 60:.0f} min)")
        ax.plot([meta["chosen_step"]], [meta["chosen_score"]], "*", ms=10, color=line.get_color())
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("training steps")
    ax.set_ylabel("validation RMSE / PID's (geo. mean)")
    ax.set_title(f"validation: {', '.join(sorted(refs))} (seeds >= {VALIDATION_SEED}); * = shipped", fontsize=9)
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)
