"""Evaluation harness: the Agent protocol (rollouts, metrics and result files build on it)."""

from nmpc_gym.evaluation.protocol import Agent

__all__ = ["Agent"]
