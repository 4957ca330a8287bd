"""Stable-Baselines3 baseline, in three parts: ``features`` (what the policy sees, shared by acting and
training), ``policy`` (the Agent adapter and model files: acting) and ``training`` (the training env
wrapper, hyperparameters, validation and the training loop); ``tuning`` holds the Optuna search."""

from agents.rl.features import FEATURE_CLIP, PREVIEW_STEPS, Features, FeatureTracker
from agents.rl.policy import ALGOS, MODEL_DIR, UNTUNED, RLAgent, default_model_path, model_stem, read_metadata
from agents.rl.training import (
    DEFAULT_STEPS,
    HYPERPARAMS,
    RLEnvWrapper,
    Validator,
    learning_curve_figure,
    make_training_env,
    train,
    training_cost,
    training_mixture,
)

__all__ = ["ALGOS", "DEFAULT_STEPS", "FEATURE_CLIP", "HYPERPARAMS", "MODEL_DIR", "PREVIEW_STEPS", "UNTUNED",
           "FeatureTracker", "Features", "RLAgent", "RLEnvWrapper", "Validator", "default_model_path",
           "learning_curve_figure", "make_training_env", "model_stem", "read_metadata", "train", "training_cost",
           "training_mixture"]
