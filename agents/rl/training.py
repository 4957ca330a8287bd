"""Training: the env as the RL algorithms see it, validation and the training loop (``train``).

A training is one ``agents.rl.config.TrainConfig`` (``SHIPPED[algo]`` and replaced fields). A model trains on a
mixture of every named reference family of its plant (``training_mixture``) and is chosen on *validation*
episodes: members of the families drawn with seeds >= VALIDATION_SEED, never the evaluation's seeds 0-99 or the
fixed references. The validation score is the geometric mean over those episodes of RMSE(agent) / RMSE(PID)
(worst output, after the 0.5 s transient): below 1 the policy beats PID on average, and the model written as
``<algo>_<Env>.zip`` is the checkpoint with the lowest score.
"""

from __future__ import annotations


import copy
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym import validation
from agents.rl.config import SAC_ENTROPY_PER_INPUT, SHIPPED, TrainConfig
from agents.rl.features import FEATURE_CLIP, Features, ObsNormalization
from agents.rl.residual import Residual
from agents.rl.reward import TRAIN_COST_CLIP, TrainingReward, policy_inputs
from agents.rl.policy import RLAgent, algo_class, model_stem, read_metadata, sb3
from nmpc_gym.task import TrackingTask
from nmpc_gym.references import BASE_REFERENCES, FAMILIES

VALIDATION_SEED = 10_000  # validation episodes use seeds VALIDATION_SEED, VALIDATION_SEED + 1, ...
VALIDATION_EPISODES = 2  # per family
DIVERGED_RATIO = 100.0  # the RMSE ratio a diverged validation episode counts as


class RLEnvWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env as the RL algorithms see it: feature observations, actions in [-1, 1], the training reward.

    The wrapper owns a feature tracker (error integral, previous action) and resets it with the episode,
    exactly as the agent adapter does, so training and acting see the same features; the reward and the
    action -> input mapping are ``agents.rl.reward``'s, as in the native batch (``vec_env.RLVecEnv``). The
    tolerance bonus runs on the native batch only. ``info["stage_cost"]`` keeps the env's own cost.

    Args:
        env: a nmpc_gym tracking env.
        features: the policy's features.
        reward: the training reward (default: the env's stage cost, unclipped).
        residual: the policy corrects a base controller (``agents.rl.residual``); None: it sets the input.
    """

    def __init__(
        self,
        env: gym.Env,
        features: Features,
        reward: TrainingReward | None = None,
        residual: Residual | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, features=features, reward=reward, residual=residual)
        gym.Wrapper.__init__(self, env)
        reward = TrainingReward() if reward is None else reward
        if not isinstance(reward, TrainingReward):
            raise ValueError(f"reward must be an agents.rl.reward.TrainingReward, got {reward!r}")
        if reward.tolerance is not None:
            raise ValueError("the tolerance bonus runs on the native batch (agents.rl.vec_env.RLVecEnv), not here")
        self.reward = reward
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
        x, r = self.task.split(self._obs)
        u = policy_inputs(a[None], self.task.u_max, self.residual, x[None], r[:1])[0]
        obs, _, terminated, truncated, info = self.env.step(u)
        cost = np.array([info["stage_cost"]])
        reward = float(self.reward(cost, u[None], self._u_prev[None], self.task.input_weights)[0])
        self._u_prev = u
        self._obs = obs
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
    features: Features | None = None,
    reward: TrainingReward | None = None,
    residual: Residual | None = None,
    **env_kwargs: Any,
) -> RLEnvWrapper:
    """The wrapped training env (default reference: ``training_mixture(env_id)``; default reward: the env's
    stage cost clipped at ``TRAIN_COST_CLIP``); ``env_kwargs`` are the env's constructor arguments."""
    env = gym.make(env_id, reference=training_mixture(env_id) if reference is None else reference, **env_kwargs)
    reward = TrainingReward(cost_clip=TRAIN_COST_CLIP) if reward is None else reward
    return RLEnvWrapper(env, features or Features.for_task(env.unwrapped.task), reward, residual)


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


def training_reward(config: TrainConfig, task: TrackingTask) -> TrainingReward:
    """The training reward of ``config`` on ``task`` (the tolerance annealed over the config's budget)."""
    return TrainingReward(
        config.reward,
        config.rate_weight,
        config.cost_clip,
        config.tolerance,
        config.steps if config.tolerance is not None else None,
        float(task.plant.rl_error_scale) if config.tolerance is not None else None,
    )


def resolved_hyperparameters(config: TrainConfig, nu: int) -> dict[str, Any]:
    """The SB3 constructor arguments of ``config`` as recorded in the metadata: the config's table, SAC's
    target entropy from the number of inputs ``nu`` unless given, ``utd``'s gradient_steps."""
    hp = copy.deepcopy(config.hyperparameters)  # a copy: SB3 edits policy_kwargs in place
    if config.algo == "sac" and "target_entropy" not in hp:
        hp["target_entropy"] = SAC_ENTROPY_PER_INPUT * nu
    if config.utd is not None:
        hp["gradient_steps"] = max(1, round(config.utd * config.n_envs))
    return hp


@dataclass
class _Training:
    """A built training: the batch, the model, the policy's features and what validation needs."""

    config: TrainConfig
    venv: Any
    model: Any
    features: Features
    hyperparameters: dict[str, Any]
    mixture: dict[str, float]
    validator: Validator
    run: _Run


def build(env_id: str, config: TrainConfig, tensorboard: Path | None = None) -> _Training:
    """The training batch (native or DummyVecEnv, optionally normalised), the SB3 model and the validator."""
    _, torch = sb3()
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    env_kwargs: dict[str, Any] = {"randomize": config.randomize} if config.randomize else {}
    if config.disturbance is not None:
        env_kwargs["disturbance_range"] = config.disturbance
    mixture = training_mixture(env_id)
    task = gym.make(env_id).unwrapped.task
    features = Features.for_task(
        task, preview_steps=config.preview_steps, increment=config.increment, history=config.history
    )
    reward = training_reward(config, task)
    if config.vec_env == "native":
        from agents.rl.vec_env import make_rl_vec_env

        venv = make_rl_vec_env(
            env_id, config.n_envs, features, reward, config.residual, reference=mixture, **env_kwargs
        )
        venv.seed(config.seed)
    else:
        venv = make_vec_env(
            lambda: make_training_env(env_id, features=features, reward=reward, residual=config.residual, **env_kwargs),
            n_envs=config.n_envs,
            seed=config.seed,
        )
    if config.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=FEATURE_CLIP)
    hp = resolved_hyperparameters(config, venv.action_space.shape[0])
    model = algo_class(config.algo)(
        "MlpPolicy",
        venv,
        seed=config.seed,
        verbose=0,
        device="cpu",
        tensorboard_log=str(tensorboard) if tensorboard else None,
        **_sb3_arguments(config, hp, venv.action_space.shape[0]),
    )
    run = _Run(features, config.residual, venv if config.normalize else None)
    return _Training(config, venv, model, features, hp, mixture, Validator(env_id), run)


def _sb3_arguments(config: TrainConfig, hp: dict[str, Any], nu: int) -> dict[str, Any]:
    """``hp`` as SB3 takes them: the learning-rate schedule as a function, TD3's action noise."""
    out = dict(hp)
    if config.lr_schedule == "linear":
        lr0 = float(hp["learning_rate"])
        out["learning_rate"] = lambda progress_remaining: lr0 * progress_remaining
    if config.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        out["action_noise"] = NormalActionNoise(np.zeros(nu), 0.1 * np.ones(nu))
    return out


def learn(training: _Training, out: Path, stem: str, progress_bar: bool = False) -> dict[str, Any]:
    """Run SB3's learn with validation and checkpoints; leave the best validated policy at
    ``<stem>.zip`` (``<stem>_interrupted.zip`` after a KeyboardInterrupt). Returns the run's outcome."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    config, model, run = training.config, training.model, training.run
    best_path = out / f"{stem}_best.zip"
    t0 = [time.perf_counter()]
    callbacks = [
        _validation_callback(training.validator, config.algo, run, config.eval_freq, best_path, t0),
        CheckpointCallback(
            save_freq=max(config.checkpoint_freq // config.n_envs, 1),
            save_path=str(out / f"{stem}_ckpt"),
            name_prefix=stem,
        ),
    ]
    t0[0] = time.perf_counter()
    interrupted = False
    try:
        model.learn(total_timesteps=config.steps, callback=callbacks, progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0[0]
    _validate_final(training, best_path, t0[0])
    path = out / (f"{stem}_interrupted.zip" if interrupted else f"{stem}.zip")
    shutil.move(str(best_path), str(path))
    return {"path": path, "wall": wall, "interrupted": interrupted}


def _validate_final(training: _Training, best_path: Path, t0: float) -> None:
    """Validate the final policy too (unless the callback just did); keep it if it is the best."""
    model, run, validator = training.model, training.run, training.validator
    done, log = int(model.num_timesteps), run.log
    if not log or log[-1][0] != done:
        log.append(
            (done, validator.score(run.agent(validator.task, training.config.algo, model)), time.perf_counter() - t0)
        )
        if log[-1][1] <= min(s for _, s, _ in log):
            _save_best(training, best_path)
    if not best_path.is_file():  # every score was NaN: keep the final policy
        _save_best(training, best_path)


def _save_best(training: _Training, best_path: Path) -> None:
    training.model.save(str(best_path))
    if training.config.normalize:
        training.run.best_normalization = ObsNormalization.of(training.venv)


def metadata(env_id: str, training: _Training, outcome: dict[str, Any], stem: str, threads: int) -> dict[str, Any]:
    """The model's metadata: its config (``"config"``: ``TrainConfig.from_metadata`` retrains it), the
    resolved hyperparameters and features, the validation curve and the chosen checkpoint, provenance."""
    from nmpc_gym.evaluation.provenance import git_commit, versions

    config, run, validator = training.config, training.run, training.validator
    done, wall, log = int(training.model.num_timesteps), outcome["wall"], run.log
    best_step, best_score, _ = min(log, key=lambda p: p[1])
    return {
        "algo": config.algo,
        "agent": agent_name(config.algo, config.residual, config.randomize, config.disturbance),
        "env_id": env_id,
        "name": stem,
        "config": config.to_json(),
        "steps": done,
        "requested_steps": config.steps,
        "seed": config.seed,
        "n_envs": config.n_envs,
        "vec_env": config.vec_env,
        "threads": threads,
        "train_cost_clip": config.cost_clip,
        "train_reward": config.reward,
        "rate_weight": config.rate_weight if config.reward == "rate" else None,
        "lr_schedule": config.lr_schedule,
        "hyperparameters": training.hyperparameters,
        "features": asdict(training.features),
        "residual": asdict(config.residual) if config.residual is not None else None,
        "obs_normalization": asdict(run.best_normalization) if run.best_normalization is not None else None,
        "tolerance": list(config.tolerance) if config.tolerance is not None else None,
        "utd": config.utd,
        "dt": features_task_dt(env_id),
        "training_references": training.mixture,
        "randomize": config.to_json()["randomize"],
        "train_wall_s": wall,
        "steps_per_s": done / wall if wall > 0 else None,
        "interrupted": outcome["interrupted"],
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


def train(
    env_id: str,
    config: TrainConfig | None = None,
    *,
    out: Path = Path("runs/train"),
    name: str | None = None,
    threads: int = 1,
    tensorboard: Path | None = None,
    progress_bar: bool = False,
) -> dict[str, Any]:
    """Train an SB3 agent on an nmpc_gym env (or your own plant's registered id) with ``config``; writes
    ``<name>.zip`` and ``.json`` into ``out``.

    Args:
        env_id: a registered nmpc_gym tracking env.
        config: the training (default: the shipped PPO, ``SHIPPED["ppo"]``; build others with
            ``dataclasses.replace(SHIPPED[algo], ...)``).
        out: the output directory (the model, its metadata, checkpoints).
        name: file stem (default ``<agent>_<Env>``, the agent ``<algo>``, ``<algo>_residual`` with a residual,
            ``<algo>_dr`` with ``randomize``).
        threads: torch threads (1: fastest for small MLPs; more can change the weights' last bits).
        tensorboard: a TensorBoard log directory (needs tensorboard).
        progress_bar: SB3's progress bar.

    The policy is validated every ``config.eval_freq`` steps (``Validator``) and at the end, checkpointed every
    ``config.checkpoint_freq`` steps and, on KeyboardInterrupt, saved as ``<stem>_interrupted.zip``. The
    written model is the best validated one. Returns the metadata (also in the .json), with ``model_path``.
    """
    config = SHIPPED["ppo"] if config is None else config
    if not isinstance(config, TrainConfig):
        raise ValueError(f"config must be an agents.rl.config.TrainConfig, got {config!r}")
    check_env_id(env_id)
    threads = validation.integer("threads", threads, minimum=1)
    sb3()[1].set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = name or model_stem(agent_name(config.algo, config.residual, config.randomize, config.disturbance), env_id)
    training = build(env_id, config, tensorboard)
    outcome = learn(training, out, stem, progress_bar)
    meta = metadata(env_id, training, outcome, stem, threads)
    outcome["path"].with_suffix(".json").write_text(json.dumps(meta, indent=2))
    meta["model_path"] = str(outcome["path"])
    return meta


def retrain(model_path: Path, *, out: Path = Path("runs/retrain"), threads: int | None = None) -> dict[str, Any]:
    """Train again the model at ``model_path`` from its metadata (its config; ``legacy_config`` for files
    written before it) into ``out``, under the same name; threads: the recorded ones by default."""
    meta = read_metadata(Path(model_path))
    config = TrainConfig.from_metadata(meta)
    return train(meta["env_id"], config, out=out, name=meta["name"], threads=threads or int(meta.get("threads", 1)))


def agent_name(algo: str, residual: Residual | None = None, randomize: Any = None, disturbance: Any = None) -> str:
    """The agent a training run makes: ``<algo>``, ``<algo>_residual`` with a residual, ``_dr`` appended with
    domain randomisation of the plant or of a disturbance (``agents.rl.policy.RL_AGENTS`` lists those with a name
    in ``agents.make``)."""
    return algo + ("_residual" if residual is not None else "") + ("_dr" if randomize or disturbance else "")


def randomize_plant(env_id: str, fraction: float = 0.3, others: float = 0.0) -> dict[str, tuple[float, float]]:
    """Domain randomisation of the true plant: its ``mismatch_field`` (pendulum m, Van der Pol mu, arm m2) drawn
    in ``1 +- fraction`` per episode and, with ``others`` > 0, every other physical field in ``1 +- others`` (not
    the input limits, g, the smoothing constant of the arm's Coulomb friction or a field that is zero, such as
    the arm's rotor inertias). The models of the
    MPC agents are not involved: "mismatch" names a model's error, this is the plant's variation."""
    for name, value in (("fraction", fraction), ("others", others)):
        validation.real(name, value, nonneg=True)
        if value >= 1:
            raise ValueError(f"the randomisation {name} must be in [0, 1), got {value!r}")
    if fraction == 0:
        raise ValueError("the randomisation fraction must be in (0, 1), got 0")
    check_env_id(env_id)
    env = gym.make(env_id).unwrapped
    plant = env.task.plant
    out = {plant.mismatch_field: (1.0 - fraction, 1.0 + fraction)}
    if others:
        skip = {*plant.limit_fields, "g", "coulomb_eps", plant.mismatch_field}
        for name in plant.params_type.field_names():
            if name not in skip and getattr(env.nominal_params, name) != 0.0:
                out[name] = (1.0 - others, 1.0 + others)
    return {name: out[name] for name in plant.params_type.field_names() if name in out}  # in field order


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
