"""Stable-Baselines3 baseline, in parts: ``features`` (what the policy sees and how its output becomes an
action, shared by acting and training), ``residual`` (the base controller a residual policy corrects),
``policy`` (the Agent adapter and model files: acting), ``training`` (the training env wrapper,
hyperparameters, validation and the training loop) and ``vec_env`` (training on the native batch);
``tuning`` holds the Optuna search and ``ablation`` the lever-by-lever ablation."""

from agents.rl.features import FEATURE_CLIP, PREVIEW_STEPS, Features, FeatureTracker
from agents.rl.policy import (
    ALGOS,
    MODEL_DIR,
    RL_AGENTS,
    UNTUNED,
    RLAgent,
    default_model_path,
    model_stem,
    read_metadata,
)
from agents.rl.residual import Residual
from agents.rl.training import (
    DEFAULT_STEPS,
    HYPERPARAMS,
    RLEnvWrapper,
    Validator,
    agent_name,
    learning_curve_figure,
    make_training_env,
    randomize_mismatch,
    train,
    training_cost,
    training_mixture,
)

__all__ = [
    "ALGOS",
    "DEFAULT_STEPS",
    "FEATURE_CLIP",
    "HYPERPARAMS",
    "MODEL_DIR",
    "PREVIEW_STEPS",
    "RL_AGENTS",
    "UNTUNED",
    "FeatureTracker",
    "Features",
    "RLAgent",
    "RLEnvWrapper",
    "Residual",
    "Validator",
    "agent_name",
    "default_model_path",
    "learning_curve_figure",
    "make_training_env",
    "model_stem",
    "randomize_mismatch",
    "read_metadata",
    "train",
    "training_cost",
    "training_mixture",
]
