"""Stable-Baselines3 baseline, in parts: ``config`` (the one training config, ``TrainConfig``, and its shipped
value per algorithm, ``SHIPPED``), ``features`` (what the policy sees and how its output becomes an action),
``reward`` (the training reward and the action -> input mapping, shared by training and acting),
``residual`` (the base controller a residual policy corrects), ``policy`` (the Agent adapter and model files:
acting), ``training`` (the training env wrapper, validation and the training loop) and ``vec_env`` (training
on the native batch). The Optuna search, the ablation and the shipping of the models are in
``experiments.rl``."""

from agents.rl.config import HYPERPARAMS, SHIPPED, TrainConfig, legacy_config, shipped_config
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
from agents.rl.reward import TrainingReward, policy_inputs
from agents.rl.training import (
    RLEnvWrapper,
    Validator,
    agent_name,
    learning_curve_figure,
    make_training_env,
    randomize_plant,
    retrain,
    train,
    training_cost,
    training_mixture,
)

__all__ = [
    "ALGOS",
    "FEATURE_CLIP",
    "HYPERPARAMS",
    "MODEL_DIR",
    "PREVIEW_STEPS",
    "RL_AGENTS",
    "SHIPPED",
    "UNTUNED",
    "FeatureTracker",
    "Features",
    "RLAgent",
    "RLEnvWrapper",
    "Residual",
    "TrainConfig",
    "TrainingReward",
    "Validator",
    "agent_name",
    "default_model_path",
    "learning_curve_figure",
    "legacy_config",
    "make_training_env",
    "model_stem",
    "policy_inputs",
    "randomize_plant",
    "read_metadata",
    "retrain",
    "shipped_config",
    "train",
    "training_cost",
    "training_mixture",
]
