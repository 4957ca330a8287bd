"""One training config: everything that decides an RL training's weights, as one frozen value.

``TrainConfig`` holds the algorithm, budget, envs, SB3 hyperparameters, reward, tolerance and learning-rate
schedules, validation and checkpoint frequencies, features, residual, randomisation and seed. ``SHIPPED`` holds
one value per algorithm, the only source of the defaults: ``training.train(env_id, config)`` trains one,
the command line (``scripts/train_rl.py``) overrides fields of ``SHIPPED[algo]``, and the shipping, ablation,
tuning and benchmark scripts build theirs with ``dataclasses.replace``. A model's metadata stores its config
(``"config"``), so ``TrainConfig.from_metadata(read_metadata(path))`` retrains it; metadata written before the
config existed is mapped field by field (``legacy_config``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, fields
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from nmpc_gym import validation
from agents.rl.features import PREVIEW_STEPS
from agents.rl.policy import ALGOS
from agents.rl.residual import Residual
from agents.rl.reward import RATE_WEIGHT, REWARDS, TRAIN_COST_CLIP, check_tolerance

LR_SCHEDULES = ("constant", "linear")
VEC_ENVS = ("native", "dummy")  # how train() batches its n_envs envs (see TrainConfig)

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


@dataclass(frozen=True)
class TrainConfig:
    """An RL training (what decides its weights); ``SHIPPED[algo]`` is the shipped value of each algorithm.

    Attributes:
        algo: "ppo", "sac" or "td3".
        steps: the budget in env steps (SB3's ``total_timesteps``; PPO rounds up to whole rollouts).
        n_envs: parallel training envs.
        hyperparameters: the SB3 constructor arguments (the full table, ``HYPERPARAMS[algo]`` by default); for
            SAC without ``target_entropy``: ``SAC_ENTROPY_PER_INPUT`` x the number of inputs.
        reward: "env" (the env's stage cost) or "rate" (the input rate penalised instead of the input size;
            ``agents.rl.reward``).
        rate_weight: the input-rate weight of ``reward="rate"``.
        cost_clip: the reward is ``-min(cost, cost_clip)``; None: unclipped.
        tolerance: (start, end) widths of the tolerance bonus, annealed geometrically over ``steps`` (in units
            of the plant's error scale; native batch only); None: no bonus.
        lr_schedule: "constant", or "linear" (the learning rate decays linearly to 0 over the training).
        eval_freq: env steps between validations (the written model is the best validated checkpoint).
        checkpoint_freq: env steps between checkpoints (they do not change the weights).
        vec_env: "native": the n_envs envs are one native batch (``agents.rl.vec_env.RLVecEnv``; the arm steps
            its compiled closed form there, which matches Pinocchio to 1e-9); "dummy": SB3's ``DummyVecEnv``
            over single envs (Python per env; the arm steps Pinocchio). For the same seed both give the same
            observations and rewards (bit for bit where the dynamics are the same).
        preview_steps: the look-ahead samples of the error features (those within the env's preview).
        increment: the policy outputs its action's change, times this (``Features.increment``); None: the action.
        normalize: normalise the policy's observations with running statistics (SB3's ``VecNormalize``); the
            statistics of the chosen checkpoint are saved with the model and applied when it acts.
        residual: train a correction of a base controller (``agents.rl.residual.Residual``); None: plain.
        randomize: domain randomisation of the true plant during training (the env's ``randomize``: field ->
            (low, high) factors; ``training.randomize_plant``); None: the nominal plant.
        disturbance: disturbance randomisation during training: each episode draws a constant input disturbance
            uniform in +-this fraction of each input's limit (the env's ``disturbance_range``); None: none.
        history: the policy also sees the current error and its own action of this many past periods (frame
            stacking of the error and input; ``Features.history``); 0: none.
        utd: SAC/TD3 update-to-data ratio: ``gradient_steps = max(1, round(utd x n_envs))`` per batch step,
            replacing the table's gradient_steps; None: the table's.
        seed: the training seed (SB3's, and env i of the batch is seeded seed + i).
    """

    algo: str
    steps: int
    n_envs: int
    hyperparameters: dict[str, Any]
    reward: str
    rate_weight: float
    eval_freq: int
    checkpoint_freq: int
    cost_clip: float | None = TRAIN_COST_CLIP
    tolerance: tuple[float, float] | None = None
    lr_schedule: str = "constant"
    vec_env: str = "native"
    preview_steps: tuple[int, ...] = PREVIEW_STEPS
    increment: float | None = None
    normalize: bool = False
    residual: Residual | None = None
    randomize: dict[str, tuple[float, float]] | None = None
    disturbance: float | None = None
    history: int = 0
    utd: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise the containers once, here
        validation.choice("algo", self.algo, ALGOS)
        for name in ("steps", "n_envs", "eval_freq", "checkpoint_freq"):
            set_(self, name, validation.integer(name, getattr(self, name), minimum=1))
        set_(self, "seed", validation.integer("seed", self.seed, minimum=0))
        self._check_hyperparameters()
        if self.reward not in REWARDS:
            raise ValueError(f"unknown training reward {self.reward!r}; valid: {list(REWARDS)}")
        validation.real("rate_weight", self.rate_weight, positive=True)
        if self.cost_clip is not None:
            validation.real("cost_clip", self.cost_clip, positive=True)
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}; valid: {list(LR_SCHEDULES)}")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"unknown vec_env {self.vec_env!r}; valid: {list(VEC_ENVS)}")
        set_(self, "tolerance", check_tolerance(self.tolerance))
        if self.tolerance is not None and self.vec_env != "native":
            raise ValueError(
                "tolerance (the annealed tolerance reward) runs on the native batch: vec_env='native', or "
                "tolerance=None (--no-tolerance)"
            )
        if not isinstance(self.preview_steps, (tuple, list)):
            raise ValueError(f"preview_steps must be a sequence of integers, got {self.preview_steps!r}")
        set_(self, "preview_steps", tuple(self.preview_steps))
        if self.increment is not None:
            validation.real("increment", self.increment, positive=True)
        validation.boolean("normalize", self.normalize)
        if self.residual is not None and not isinstance(self.residual, Residual):
            raise ValueError(f"residual must be an agents.rl.residual.Residual or None, got {self.residual!r}")
        set_(self, "randomize", _ranges(self.randomize))
        if self.disturbance is not None:
            validation.real("disturbance", self.disturbance, positive=True)
            if self.disturbance > 1.0:
                raise ValueError(f"disturbance is a fraction of the input limit in (0, 1], got {self.disturbance!r}")
        set_(self, "history", validation.integer("history", self.history, minimum=0))
        self._check_utd()

    def _check_hyperparameters(self) -> None:
        if not isinstance(self.hyperparameters, dict):
            raise ValueError(f"hyperparameters must be a dict, got {self.hyperparameters!r}")
        valid = set(HYPERPARAMS[self.algo]) | ({"target_entropy"} if self.algo == "sac" else set())
        unknown = sorted(set(self.hyperparameters) - valid)
        if unknown:
            raise ValueError(f"unknown hyperparameter(s) {unknown} for {self.algo}; valid: {sorted(valid)}")
        object.__setattr__(self, "hyperparameters", copy.deepcopy(self.hyperparameters))  # SB3 edits policy_kwargs

    def _check_utd(self) -> None:
        if self.utd is None:
            return
        if self.algo == "ppo":
            raise ValueError("utd (update-to-data ratio) applies to the off-policy algorithms ['sac', 'td3'], not ppo")
        validation.real("utd", self.utd, positive=True)

    def to_json(self) -> dict[str, Any]:
        """The config as JSON data (``from_json`` reads it back equal)."""
        data = asdict(self)
        data["residual"] = asdict(self.residual) if self.residual is not None else None
        data["tolerance"] = list(self.tolerance) if self.tolerance is not None else None
        data["preview_steps"] = list(self.preview_steps)
        data["randomize"] = {k: list(v) for k, v in self.randomize.items()} if self.randomize else self.randomize
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TrainConfig:
        """The config of ``to_json``'s data; unknown or missing fields are errors."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}; valid: {sorted(names)}")
        data = dict(data)
        data["residual"] = Residual.from_json(data.get("residual"))
        return cls(**data)

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> TrainConfig:
        """The config a model was trained with, from its metadata (``policy.read_metadata``): the stored
        ``"config"``, or for files written before it the mapping ``legacy_config``."""
        return cls.from_json(meta["config"]) if "config" in meta else legacy_config(meta)


def _ranges(randomize: Any) -> dict[str, tuple[float, float]] | None:
    if randomize is None:
        return None
    if not isinstance(randomize, dict) or not randomize:
        raise ValueError(f"randomize must be a non-empty dict field -> (low, high), or None, got {randomize!r}")
    out = {}
    for key, value in randomize.items():
        if not isinstance(value, (tuple, list)) or len(value) != 2:
            raise ValueError(f"randomize[{key!r}] must be (low, high), got {value!r}")
        out[str(key)] = (
            validation.real(f"randomize[{key!r}][0]", value[0]),
            validation.real(f"randomize[{key!r}][1]", value[1]),
        )
    return out


# The shipped trainings, one per algorithm: the only source of the defaults.
# PPO (agents/models/ppo_*.zip, ppo_residual_*, ppo_dr_*; experiments.rl.ship): the recorded search
# (docs/rl_tuning_ppo.md) with the levers the ablation found to help (docs/rl_ablation.md), validated every
# 250k steps (ppo_dr adds DR_LEVERS). SAC (not a default agent) and the untuned TD3: one env, the env's reward,
# validated every 10k steps; the shipped sac_*.zip (the v0 envs) predate the native batch and the tuned SAC table:
# their configs (legacy_config) are this one on DummyVecEnv with their recorded hyperparameters (and the arm's
# "rate" reward).
SHIPPED: Mapping[str, TrainConfig] = MappingProxyType(
    {
        "ppo": TrainConfig(
            algo="ppo",
            steps=2_000_000,
            n_envs=128,
            hyperparameters=HYPERPARAMS["ppo"],
            reward="rate",
            rate_weight=RATE_WEIGHT,
            eval_freq=250_000,
            checkpoint_freq=1_000_000,
            tolerance=(1.0, 0.05),
            lr_schedule="linear",
        ),
        **{
            algo: TrainConfig(
                algo=algo,
                steps=240_000,
                n_envs=1,
                hyperparameters=HYPERPARAMS[algo],
                reward="env",
                rate_weight=RATE_WEIGHT,
                eval_freq=10_000,
                checkpoint_freq=50_000,
            )
            for algo in ("sac", "td3")
        },
    }
)  # read-only: build other configs with dataclasses.replace


# ppo_dr's levers on top of SHIPPED["ppo"], the off-nominal ablation's choice (docs/rl_offnominal.md): a constant
# input disturbance drawn per episode in +-0.15 x each input's limit, and the errors and inputs of the last 4 periods
# as features (the legacy Van der Pol v0's ppo_dr keeps the mismatch field in 1 +- 0.3 instead)
DR_LEVERS: Mapping[str, Any] = MappingProxyType({"disturbance": 0.15, "history": 4})


def shipped_config(algo: str) -> TrainConfig:
    """``SHIPPED[algo]``, with a clear error for an unknown algorithm."""
    if algo not in SHIPPED:
        raise ValueError(f"unknown RL algorithm {algo!r}; valid: {list(ALGOS)}")
    return SHIPPED[algo]


def legacy_config(meta: dict[str, Any]) -> TrainConfig:
    """The config of a model whose metadata predates ``"config"`` (every model shipped before it), field by
    field:

    - algo, seed, n_envs (default 1), the resolved ``hyperparameters``, ``randomize``, ``residual``, ``utd``:
      as recorded; steps: ``requested_steps``;
    - reward: ``train_reward`` (absent: "env"); rate_weight: recorded (absent or None: ``RATE_WEIGHT``);
      cost_clip: ``train_cost_clip``; tolerance, lr_schedule: recorded (absent: None, "constant");
    - vec_env: recorded (absent: "dummy", the only path before the native batch);
    - preview_steps and increment: from ``features``; normalize: whether ``obs_normalization`` is recorded;
    - eval_freq (not recorded): the roundest frequency that reproduces ``validation_timesteps`` (a validation
      runs at the first batch step with ``num_timesteps % eval_freq < n_envs``; every frequency that gives the
      same validation steps gives the same training; the shipped PPO: 250000, SAC: 10000);
    - checkpoint_freq (not recorded; it does not change the weights): ``SHIPPED[algo]``'s.
    """
    algo, n_envs = meta["algo"], int(meta.get("n_envs", 1))
    features = meta["features"]
    return TrainConfig(
        algo=algo,
        steps=int(meta["requested_steps"]),
        n_envs=n_envs,
        hyperparameters=meta["hyperparameters"],
        reward=meta.get("train_reward") or "env",
        rate_weight=meta.get("rate_weight") or RATE_WEIGHT,
        cost_clip=meta.get("train_cost_clip"),
        tolerance=tuple(meta["tolerance"]) if meta.get("tolerance") is not None else None,
        lr_schedule=meta.get("lr_schedule") or "constant",
        eval_freq=_eval_freq(meta["validation_timesteps"], n_envs, int(meta["steps"])),
        checkpoint_freq=shipped_config(algo).checkpoint_freq,
        vec_env=meta.get("vec_env") or "dummy",
        preview_steps=tuple(features["preview_steps"]),
        increment=features.get("increment"),
        normalize=meta.get("obs_normalization") is not None,
        residual=Residual.from_json(meta.get("residual")),
        randomize=meta.get("randomize"),
        utd=meta.get("utd"),
        seed=int(meta["seed"]),
    )


def _validated_at(eval_freq: int, n_envs: int, done: int) -> list[int]:
    """The validation steps of a training of ``done`` steps (the callback's rule, then the final policy)."""
    steps = [t for t in range(n_envs, done + 1, n_envs) if t % eval_freq < n_envs]
    return steps if steps and steps[-1] == done else [*steps, done]


def _eval_freq(timesteps: list[int], n_envs: int, done: int) -> int:
    """The roundest eval_freq (most trailing zeros; the largest of equally round ones) whose validation steps
    are ``timesteps`` (every such frequency gives the same training: validation draws no training randomness)."""
    first = int(timesteps[0])
    candidates = sorted(range(max(first - n_envs + 1, 1), first + 1), key=lambda f: (_roundness(f), f), reverse=True)
    for f in candidates:
        if _validated_at(f, n_envs, done) == list(timesteps):
            return f
    if len(timesteps) == 1:  # only the final policy was validated: any frequency above the budget
        return max(done + 1, 10 ** math.ceil(math.log10(done + 1)))
    raise ValueError(f"no eval_freq reproduces the recorded validation steps {timesteps[:4]}... (n_envs {n_envs})")


def _roundness(n: int) -> int:
    k = 0
    while n % 10 == 0 and n > 0:
        n, k = n // 10, k + 1
    return k


__all__ = [
    "DR_LEVERS",
    "HYPERPARAMS",
    "LR_SCHEDULES",
    "SAC_ENTROPY_PER_INPUT",
    "SHIPPED",
    "VEC_ENVS",
    "TrainConfig",
    "legacy_config",
    "shipped_config",
]
