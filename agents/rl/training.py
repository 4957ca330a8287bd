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

from nmpc_gym import validation
from agents.rl.features import FEATURE_CLIP, PREVIEW_STEPS, Features, ObsNormalization
from agents.rl.residual import Residual
from agents.rl.policy import ALGOS, RLAgent, algo_class, model_stem, read_metadata, sb3
from nmpc_gym.task import TrackingTask
from nmpc_gym.references import BASE_REFERENCES, FAMILIES

TRAIN_COST_CLIP = 10.0  # training reward = -min(stage cost, this): a bounded critic target
REWARDS = ("env", "rate")  # the training reward: the env's stage cost, or with the input rate penalised instead
LR_SCHEDULES = ("constant", "linear")
VEC_ENVS = ("native", "dummy")  # how train() batches its n_envs envs (see train)
RATE_WEIGHT = 10.0  # "rate": the weight on (u - u_prev)^2, times the env's input weights
VALIDATION_SEED = 10_000  # validation episodes use seeds VALIDATION_SEED, VALIDATION_SEED + 1, ...
VALIDATION_EPISODES = 2  # per family
DIVERGED_RATIO = 100.0  # the RMSE ratio a diverged validation episode counts as

# Hyperparameters, per algorithm, in one place. Starting point: rl-zoo3's tuned Pendulum-v1 values
# (SAC: lr 1e-3; TD3: lr 1e-3, gamma 0.98, normal noise 0.1; PPO: gamma 0.9, n_steps 1024, gae_lambda
# 0.95, lr 1e-3, use_sde) with smaller networks for speed on 2 CPU cores. SAC's gamma, learning rate,
# width, tau and entropy target are the best of the recorded Optuna search (docs/rl_tuning.md: 6 trials
# of 30k steps on Van der Pol). PPO's are the best of its recorded search on the native batch of the arm
# (docs/rl_tuning_ppo.md: 10 trials of 1.5M steps; trial 9), with SHIPPED's n_envs, reward and schedule.
# TD3 is untuned.
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "sac": {
        "learning_rate": 1.8e-3,
        "buffer_size": 300_000,
        "learning_starts": 1_000,
        "batch_size": 256,
        "gamma": 0.99,
        "tau": 0.02,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [128, 128]},
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 200_000,
        "learning_starts": 1_000,
        "batch_size": 256,
        "gamma": 0.98,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "ppo": {
        "learning_rate": 3.1e-4,
        "n_steps": 128,
        "batch_size": 1024,
        "gamma": 0.98,
        "gae_lambda": 0.95,
        "n_epochs": 10,
        "ent_coef": 0.0,
        "clip_range": 0.2,
        "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -1.0},
    },
}
SAC_ENTROPY_PER_INPUT = -2.0  # SAC's target entropy is this x the number of inputs (SB3's "auto": -1 x)
# The shipped PPO (agents/models/ppo_*.zip, ppo_residual_*, ppo_dr_*): train() keywords on top of
# HYPERPARAMS["ppo"]; from the recorded search (docs/rl_tuning_ppo.md), checked lever by lever by the ablation
# (docs/rl_ablation.md)
SHIPPED: dict[str, Any] = {
    "reward": "rate",
    "n_envs": 128,
    "rate_weight": 10.0,
    "lr_schedule": "linear",
    "tolerance": (1.0, 0.05),
}
DEFAULT_STEPS = 240_000  # train()'s budget when none is given (the shipped PPO: experiments.rl.ship.SHIPPED_STEPS)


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

    def __init__(
        self,
        env: gym.Env,
        features: Features,
        cost_clip: float | None = None,
        reward: str = "env",
        residual: Residual | None = None,
        rate_weight: float = RATE_WEIGHT,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, features=features, cost_clip=cost_clip, reward=reward, residual=residual, rate_weight=rate_weight
        )
        gym.Wrapper.__init__(self, env)
        if reward not in REWARDS:
            raise ValueError(f"unknown training reward {reward!r}; valid: {list(REWARDS)}")
        self.cost_clip, self.reward, self.rate_weight = cost_clip, reward, rate_weight
        self.task: TrackingTask = env.unwrapped.task
        self.features = features
        self.tracker = features.tracker(self.task)
        self.residual = residual.streams(self.task) if residual is not None else None
        n = features.dim(self.task)
        self.observation_space = gym.spaces.Box(-FEATURE_CLIP, FEATURE_CLIP, (n,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.nu,), np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.tracker.reset()
        self._u_prev = np.zeros(self.task.nu)
        if self.residual is not None:
            self.residual.reset()
        self._obs = obs
        return self.tracker.features(*self.task.split(obs)), info

    def step(self, action):
        a = self.tracker.action(action)
        if self.residual is None:
            u = a * self.task.u_max
        else:
            x, r = self.task.split(self._obs)
            u = self.residual.inputs(x[None], r[:1], a[None])[0]
        obs, reward, terminated, truncated, info = self.env.step(u)
        cost = info["stage_cost"]
        if self.reward == "rate":  # the input-rate penalty of the MPC agents instead of the input-size one
            w = self.task.input_weights
            cost = cost - float(np.sum(w * u**2)) + self.rate_weight * float(np.sum(w * (u - self._u_prev) ** 2))
        self._u_prev = u
        self._obs = obs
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


def make_training_env(
    env_id: str,
    reference: Any = None,
    cost_clip: float | None = TRAIN_COST_CLIP,
    features: Features | None = None,
    reward: str = "env",
    residual: Residual | None = None,
    rate_weight: float = RATE_WEIGHT,
    **env_kwargs: Any,
) -> RLEnvWrapper:
    """The wrapped training env (default reference: ``training_mixture(env_id)``)."""
    env = gym.make(env_id, reference=training_mixture(env_id) if reference is None else reference, **env_kwargs)
    return RLEnvWrapper(
        env, features or Features.for_task(env.unwrapped.task), cost_clip, reward, residual, rate_weight
    )


class Validator:
    """Scores a policy on the validation episodes against PID (see the module docstring)."""

    def __init__(
        self, env_id: str, references: tuple[str, ...] = FAMILIES, episodes: int = VALIDATION_EPISODES
    ) -> None:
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


class _Run:
    """What the validation callback needs of a training run: the policy's features, residual and live
    observation normalisation, and the log it writes."""

    def __init__(self, features: Features, residual: Residual | None, vec_normalize: Any) -> None:
        self.features, self.residual, self.vec_normalize = features, residual, vec_normalize
        self.log: list[tuple[int, float, float]] = []  # (steps, score, wall s)
        self.best_normalization: ObsNormalization | None = None

    def agent(self, task: TrackingTask, algo: str, model: Any) -> RLAgent:
        norm = None if self.vec_normalize is None else self.vec_normalize.normalize_obs
        return RLAgent.from_model(task, algo, model, self.features, self.residual, norm)


def _validation_callback(
    validator: Validator, algo: str, run: _Run, eval_freq: int, best_path: Path, t0: list[float]
) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class ValidationCallback(BaseCallback):
        """Every ``eval_freq`` steps: validation score, and the best model saved to ``best_path``."""

        def __init__(self) -> None:
            super().__init__()
            self.best = np.inf

        def _on_step(self) -> bool:
            if self.num_timesteps % eval_freq < self.training_env.num_envs:
                s = validator.score(run.agent(validator.task, algo, self.model))
                run.log.append((int(self.num_timesteps), s, time.perf_counter() - t0[0]))
                if s < self.best:
                    self.best = s
                    self.model.save(str(best_path))
                    if run.vec_normalize is not None:
                        run.best_normalization = ObsNormalization.of(run.vec_normalize)
            return True

    return ValidationCallback()


def _tolerance_callback(rl_vec: Any, tolerance: tuple[float, float], steps: int) -> Any:
    """Anneals ``rl_vec.tolerance`` geometrically from tolerance[0] to tolerance[1] over ``steps``."""
    from stable_baselines3.common.callbacks import BaseCallback

    start, end = tolerance

    class ToleranceCallback(BaseCallback):
        def _on_step(self) -> bool:
            rl_vec.tolerance = start * (end / start) ** min(self.num_timesteps / steps, 1.0)
            return True

    rl_vec.tolerance = start
    return ToleranceCallback()


def train(
    env_id: str,
    *,
    algo: str = "sac",
    steps: int | None = None,
    seed: int = 0,
    n_envs: int = 1,
    out: Path = Path("runs/train"),
    eval_freq: int = 10_000,
    checkpoint_freq: int = 50_000,
    tensorboard: Path | None = None,
    progress_bar: bool = False,
    threads: int = 1,
    hyperparameters: dict[str, Any] | None = None,
    randomize: dict[str, tuple[float, float]] | None = None,
    name: str | None = None,
    reward: str = "env",
    vec_env: str = "native",
    residual: Residual | None = None,
    increment: float | None = None,
    preview_steps: tuple[int, ...] = PREVIEW_STEPS,
    normalize: bool = False,
    tolerance: tuple[float, float] | None = None,
    utd: float | None = None,
    rate_weight: float = RATE_WEIGHT,
    lr_schedule: str = "constant",
) -> dict[str, Any]:
    """Train an SB3 agent on an nmpc_gym env (or your own plant's registered id); writes ``<name>.zip`` and
    ``.json`` into ``out``.

    Args:
        hyperparameters: overrides of ``HYPERPARAMS[algo]`` (the tuner's trials).
        randomize: domain randomisation of the true plant during training (the env's ``randomize``).
        name: file stem (default ``<agent>_<Env>``, the agent ``<algo>``, ``<algo>_residual`` with a residual,
            ``<algo>_dr`` with ``randomize``).
        reward: the training reward, "env" or "rate" (``RLEnvWrapper``).
        vec_env: "native": the ``n_envs`` envs are one native batch (``agents.rl.vec_env.RLVecEnv``; the arm
            steps its compiled closed form there, which matches Pinocchio to 1e-9); "dummy": SB3's
            ``DummyVecEnv`` over single envs (Python per env; the arm steps Pinocchio). For the same seed both
            give the same observations and rewards (bit for bit where the dynamics are the same).
        residual: train a correction of a base controller (``agents.rl.residual.Residual``).
        increment: the policy outputs its action's change, times this (``Features.increment``).
        preview_steps: the look-ahead samples of the error features (those within the env's preview).
        normalize: normalise the policy's observations with running statistics (SB3's ``VecNormalize``);
            the statistics of the chosen checkpoint are saved with the model and applied when it acts.
        tolerance: (start, end): add the tolerance bonus of ``RLVecEnv`` with its width (in units of the
            plant's error scale) annealed geometrically from start to end over the training (native only).
        rate_weight: the input-rate weight of ``reward="rate"``.
        lr_schedule: "constant" or "linear" (the learning rate decays linearly to 0 over the training).
        utd: SAC/TD3 update-to-data ratio: gradient steps per env step (``gradient_steps = utd x n_envs``
            per batch step); default: the table's gradient_steps per batch step.

    The policy is validated every ``eval_freq`` steps (``Validator``), checkpointed every
    ``checkpoint_freq`` steps and, on KeyboardInterrupt, saved as ``<stem>_interrupted.zip``. The written
    model is the best validated one. Returns the metadata (also in the .json).
    """
    check_env_id(env_id)
    if vec_env not in VEC_ENVS:
        raise ValueError(f"unknown vec_env {vec_env!r}; valid: {list(VEC_ENVS)}")
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {list(ALGOS)}")
    if reward not in REWARDS:
        raise ValueError(f"unknown training reward {reward!r}; valid: {list(REWARDS)}")
    steps = DEFAULT_STEPS if steps is None else steps
    for key, v in (
        ("steps", steps),
        ("n_envs", n_envs),
        ("eval_freq", eval_freq),
        ("checkpoint_freq", checkpoint_freq),
        ("threads", threads),
    ):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{key} must be an integer >= 1, got {v!r}")
    if lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"unknown lr_schedule {lr_schedule!r}; valid: {list(LR_SCHEDULES)}")
    validation.real("rate_weight", rate_weight, positive=True)
    if residual is not None and not isinstance(residual, Residual):
        raise ValueError(f"residual must be an agents.rl.residual.Residual, got {residual!r}")
    if tolerance is not None:
        if vec_env != "native":
            raise ValueError("tolerance (the annealed tolerance reward) runs on the native batch: vec_env='native'")
        if len(tolerance) != 2 or not all(isinstance(t, (int, float)) and 0 < t < np.inf for t in tolerance):
            raise ValueError(f"tolerance must be (start, end), two widths > 0, got {tolerance!r}")
    if utd is not None:
        if "gradient_steps" in (hyperparameters or {}):
            raise ValueError("give utd or hyperparameters['gradient_steps'], not both (utd sets gradient_steps)")
        if algo == "ppo":
            raise ValueError("utd (update-to-data ratio) applies to the off-policy algorithms ['sac', 'td3'], not ppo")
        if not isinstance(utd, (int, float)) or not 0 < utd < np.inf:
            raise ValueError(f"utd must be a number > 0, got {utd!r}")
    valid = set(HYPERPARAMS[algo]) | ({"target_entropy"} if algo == "sac" else set())
    unknown = sorted(set(hyperparameters or {}) - valid)
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown} for {algo}; valid: {sorted(valid)}")
    _, torch = sb3()
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    agent = agent_name(algo, residual, randomize)
    stem = name or model_stem(agent, env_id)
    env_kwargs = {"randomize": randomize} if randomize else {}
    mixture = training_mixture(env_id)
    features = Features.for_task(gym.make(env_id).unwrapped.task, preview_steps=preview_steps, increment=increment)
    rl_vec = None
    if vec_env == "native":
        from agents.rl.vec_env import make_rl_vec_env

        venv = make_rl_vec_env(
            env_id, n_envs, features, TRAIN_COST_CLIP, reward, residual, rate_weight, reference=mixture, **env_kwargs
        )
        venv.seed(seed)
        rl_vec = venv.venv
    else:
        venv = make_vec_env(
            lambda: make_training_env(
                env_id, features=features, reward=reward, residual=residual, rate_weight=rate_weight, **env_kwargs
            ),
            n_envs=n_envs,
            seed=seed,
        )
    if normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=FEATURE_CLIP)
    hp = copy.deepcopy(HYPERPARAMS[algo])  # SB3 edits policy_kwargs in place
    if algo == "sac":
        hp["target_entropy"] = SAC_ENTROPY_PER_INPUT * venv.action_space.shape[0]
    hp.update(copy.deepcopy(hyperparameters or {}))
    if utd is not None:
        hp["gradient_steps"] = max(1, round(utd * n_envs))
    sb3_hp = dict(hp)
    if lr_schedule == "linear":
        lr0 = float(hp["learning_rate"])
        sb3_hp["learning_rate"] = lambda progress_remaining: lr0 * progress_remaining
    if algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        nu = venv.action_space.shape[0]
        sb3_hp["action_noise"] = NormalActionNoise(np.zeros(nu), 0.1 * np.ones(nu))
    model = algo_class(algo)(
        "MlpPolicy",
        venv,
        seed=seed,
        verbose=0,
        device="cpu",
        tensorboard_log=str(tensorboard) if tensorboard else None,
        **sb3_hp,
    )
    validator = Validator(env_id)
    run = _Run(features, residual, venv if normalize else None)
    best_path = out / f"{stem}_best.zip"
    t0 = [time.perf_counter()]
    callbacks = [
        _validation_callback(validator, algo, run, eval_freq, best_path, t0),
        CheckpointCallback(
            save_freq=max(checkpoint_freq // n_envs, 1), save_path=str(out / f"{stem}_ckpt"), name_prefix=stem
        ),
    ]
    if tolerance is not None:
        callbacks.append(_tolerance_callback(rl_vec, tolerance, steps))
    t0[0] = time.perf_counter()
    interrupted = False
    try:
        model.learn(total_timesteps=steps, callback=callbacks, progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0[0]
    done = int(model.num_timesteps)
    path = out / (f"{stem}_interrupted.zip" if interrupted else f"{stem}.zip")
    log = run.log
    if not log or log[-1][0] != done:  # validate the final policy too
        log.append((done, validator.score(run.agent(validator.task, algo, model)), time.perf_counter() - t0[0]))
        if log[-1][1] <= min(s for _, s, _ in log):
            model.save(str(best_path))
            if normalize:
                run.best_normalization = ObsNormalization.of(venv)
    if not best_path.is_file():  # every score was NaN: keep the final policy
        model.save(str(best_path))
        if normalize:
            run.best_normalization = ObsNormalization.of(venv)
    best_step, best_score, _ = min(log, key=lambda p: p[1])
    shutil.move(str(best_path), str(path))
    from nmpc_gym.evaluation.provenance import git_commit, versions

    meta = {
        "algo": algo,
        "agent": agent,
        "env_id": env_id,
        "name": stem,
        "steps": done,
        "requested_steps": steps,
        "seed": seed,
        "n_envs": n_envs,
        "vec_env": vec_env,
        "threads": threads,
        "train_cost_clip": TRAIN_COST_CLIP,
        "train_reward": reward,
        "rate_weight": rate_weight if reward == "rate" else None,
        "lr_schedule": lr_schedule,
        "hyperparameters": hp,
        "features": asdict(features),
        "residual": asdict(residual) if residual is not None else None,
        "obs_normalization": asdict(run.best_normalization) if run.best_normalization is not None else None,
        "tolerance": list(tolerance) if tolerance is not None else None,
        "utd": utd,
        "dt": features_task_dt(env_id),
        "training_references": mixture,
        "randomize": randomize,
        "train_wall_s": wall,
        "steps_per_s": done / wall if wall > 0 else None,
        "interrupted": interrupted,
        "validation": {
            "references": list(FAMILIES),
            "seeds": sorted({s for _, s in validator.cases}),
            "score": "geometric mean of RMSE(agent) / RMSE(PID), worst output, after 0.5 s",
            "pid_rmse": validator.pid_rmse,
        },
        "validation_timesteps": [t for t, _, _ in log],
        "validation_score": [s for _, s, _ in log],
        "validation_wall_s": [w for _, _, w in log],
        "chosen_step": best_step,
        "chosen_score": best_score,
        "versions": versions(),
        "git": git_commit(),
    }
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    meta["model_path"] = str(path)
    return meta


def agent_name(algo: str, residual: Residual | None = None, randomize: Any = None) -> str:
    """The agent a training run makes: ``<algo>``, ``<algo>_residual`` with a residual, ``_dr`` appended with
    domain randomisation (``agents.rl.policy.RL_AGENTS`` lists those with a name in ``agents.make``)."""
    return algo + ("_residual" if residual is not None else "") + ("_dr" if randomize else "")


def randomize_mismatch(env_id: str, fraction: float = 0.3) -> dict[str, tuple[float, float]]:
    """Domain randomisation of the plant's mismatch field (pendulum m, Van der Pol mu, arm m2) by
    ``1 +- fraction``: the ``randomize`` of ``ppo_dr``."""
    validation.real("fraction", fraction, positive=True)
    if fraction >= 1:
        raise ValueError(f"the randomisation fraction must be in (0, 1), got {fraction!r}")
    check_env_id(env_id)
    return {gym.make(env_id).unwrapped.task.plant.mismatch_field: (1.0 - fraction, 1.0 + fraction)}


def check_env_id(env_id: str) -> None:
    """A registered id whose env is a nmpc_gym tracking env (the shipped ones or your own plant's)."""
    import nmpc_gym
    from nmpc_gym.envs.base import TrackingEnv

    if env_id not in gym.registry:
        raise ValueError(
            f"unknown env {env_id!r}; valid: {list(nmpc_gym.ENV_IDS)} or an id registered with "
            "nmpc_gym.register_plant_env"
        )
    if not isinstance(gym.make(env_id).unwrapped, TrackingEnv):
        raise ValueError(
            f"{env_id!r} is not a nmpc_gym tracking env; valid: {list(nmpc_gym.ENV_IDS)} or an id "
            "registered with nmpc_gym.register_plant_env"
        )


def features_task_dt(env_id: str) -> float:
    """The control period a model is trained at (the env's default): the integral feature's gain uses it."""
    return float(gym.make(env_id).unwrapped.dt)


def training_cost(meta: dict[str, Any]) -> str:
    """'3.0M steps, 64 envs, 240 s (12.5k steps/s), 1 thread' from a model's metadata (the summary's
    training-cost column)."""
    steps = meta["steps"]
    size = f"{steps / 1e6:.1f}M" if steps >= 1e6 else f"{steps / 1000:.0f}k"
    threads = meta.get("threads", 1)
    return (
        f"{size} steps, {meta.get('n_envs', 1)} env{'s' if meta.get('n_envs', 1) != 1 else ''}, "
        f"{meta['train_wall_s']:.0f} s ({steps / meta['train_wall_s'] / 1000:.1f}k steps/s), {threads} "
        f"thread{'s' if threads != 1 else ''}"
    )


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
        (line,) = ax.plot(
            meta["validation_timesteps"],
            meta["validation_score"],
            marker="o",
            ms=3,
            label=f"{meta['name']} ({meta['train_wall_s'] / 60:.0f} min)",
        )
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
