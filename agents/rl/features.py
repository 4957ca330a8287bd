"""The observation transform of the RL agents, shared by acting and training (saved with every model).

RL policies see a scaled, compact version of the env observation (the MPC agents see the same raw
observation):

- the state divided by per-plant scales (``Plant.rl_state_scale``);
- the previewed tracking errors r(t + j dt) - y(t) at a few look-ahead steps j (``preview_steps``),
  divided by ``Plant.rl_error_scale``;
- integral action: the running integral of the current error, ``I += e(t) dt / (error_scale *
  integral_time)``, clamped to +-``integral_clip`` (anti-windup by clamping);
- the previous action in [-1, 1] (the policy's own last output);
- optionally (``history`` = h > 0) a short history: the scaled current error of the h previous periods and the
  h actions before the previous one (frame stacking of the error and the input).

With ``increment`` the policy outputs the *change* of its action: ``a = clip(a_prev + increment * out,
-1, 1)``, so holding an input needs no particular output (integral action in the structure) and the
input rate is bounded by ``increment`` per step.

Every feature is clipped to +-FEATURE_CLIP. The integral and the previous action are state: a
``FeatureTracker`` holds them, the agent adapter and the training wrapper own one each and reset it with
the episode, so act() stays a function of the observations of the episode so far and is deterministic.
One tracker serves a whole batch of episode streams (``n`` of them: the native batched env's training
adapter, ``agents.rl.vec_env``); the single-stream calls are the batch of one, so the two cannot differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nmpc_gym import validation
from nmpc_gym.task import TrackingTask

PREVIEW_STEPS = (0, 1, 2, 4, 8, 16, 32)  # look-ahead samples of the error features
FEATURE_CLIP = 10.0


@dataclass(frozen=True)
class Features:
    """What the policy sees (the spec; ``tracker(task)`` makes the stateful transform).

    Attributes:
        state_scale: per-state divisors.
        error_scale: divisor of the tracking errors.
        preview_steps: look-ahead samples of the error features.
        integral_time: time constant tau of the error integral [s]; None: no integral feature.
        integral_clip: anti-windup bound of the (scaled) integral.
        previous_action: whether the previous action is a feature.
        increment: None: the policy outputs its action; a number in (0, 2]: it outputs the action's change
            per step, times this (``FeatureTracker.batch_action``).
        history: h past periods of the current error e(t-1) ... e(t-h) and of the action a(t-2) ... a(t-h-1)
            (zero before the episode's start); 0: none.
    """

    state_scale: tuple[float, ...]
    error_scale: float
    preview_steps: tuple[int, ...]
    integral_time: float | None = None
    integral_clip: float = 3.0
    previous_action: bool = False
    increment: float | None = None
    history: int = 0

    def __post_init__(self) -> None:
        if np.any(validation.real_array("state_scale", self.state_scale) <= 0):
            raise ValueError(f"state_scale must be > 0, got {self.state_scale!r}")
        validation.real("error_scale", self.error_scale, positive=True)
        if (
            not self.preview_steps
            or self.preview_steps[0] != 0
            or any(not isinstance(j, int) or j < 0 for j in self.preview_steps)
        ):
            raise ValueError(
                f"preview_steps must be integers >= 0 starting with 0 (the current error), got {self.preview_steps!r}"
            )
        if self.integral_time is not None:
            validation.real("integral_time", self.integral_time, positive=True)
        validation.real("integral_clip", self.integral_clip, positive=True)
        validation.boolean("previous_action", self.previous_action)
        validation.integer("history", self.history, minimum=0)
        if self.increment is not None:
            validation.real("increment", self.increment, positive=True)
            if self.increment > 2.0:
                raise ValueError(
                    f"increment must be in (0, 2] (a change of the [-1, 1] action per step), got {self.increment!r}"
                )
            if not self.previous_action:
                raise ValueError(
                    "increment (the policy outputs the action's change) needs previous_action=True: "
                    "the policy must see the action it changes"
                )

    @classmethod
    def for_task(
        cls,
        task: TrackingTask,
        integral_time: float | None = 1.0,
        previous_action: bool = True,
        preview_steps: tuple[int, ...] = PREVIEW_STEPS,
        increment: float | None = None,
        history: int = 0,
    ) -> Features:
        """The default features of a task (the plant's scales, the ``preview_steps`` the task offers)."""
        steps = tuple(j for j in preview_steps if j <= task.preview)
        return cls(
            tuple(task.plant.rl_state_scale),
            float(task.plant.rl_error_scale),
            steps,
            integral_time=integral_time,
            previous_action=previous_action,
            increment=increment,
            history=history,
        )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Features:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def dim(self, task: TrackingTask) -> int:
        return (
            task.nx
            + len(self.preview_steps) * task.ny
            + (task.ny if self.integral_time else 0)
            + (task.nu if self.previous_action else 0)
            + self.history * (task.ny + task.nu)
        )

    def tracker(self, task: TrackingTask, n: int = 1) -> FeatureTracker:
        return FeatureTracker(self, task, n)


class FeatureTracker:
    """The stateful feature transform of ``n`` episode streams: call ``reset()`` at each episode start,
    ``features(x, r_preview)`` once per step, then ``action(policy output)`` (which records the action in
    [-1, 1] it returns); the ``batch_`` methods do the same for the rows of a batch (all n, or the streams
    listed in ``rows``)."""

    def __init__(self, spec: Features, task: TrackingTask, n: int = 1) -> None:
        if task.preview < max(spec.preview_steps):
            raise ValueError(f"these features need preview >= {max(spec.preview_steps)}, got {task.preview}")
        self.spec, self.task = spec, task
        self._steps = list(spec.preview_steps)
        self._state_scale = np.asarray(spec.state_scale, float)
        if len(self._state_scale) != task.nx:
            raise ValueError(f"state_scale has {len(self._state_scale)} values, the task has {task.nx} states")
        self._gain = task.dt / (spec.error_scale * spec.integral_time) if spec.integral_time else 0.0
        self.n = validation.integer("n", n, minimum=1)
        self.integral = np.zeros((self.n, task.ny))
        self.last_action = np.zeros((self.n, task.nu))
        self.error_history = np.zeros((self.n, spec.history, task.ny))  # e(t-1) ... e(t-h), scaled
        self.action_history = np.zeros((self.n, spec.history, task.nu))  # a(t-2) ... a(t-h-1)
        self._stream0 = None if self.n == 1 else np.zeros(1, dtype=np.int64)  # the rows of stream 0

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Start new episodes in every stream (or in the streams ``rows``, indices or a bool mask)."""
        rows = slice(None) if rows is None else rows
        self.integral[rows] = 0.0
        self.last_action[rows] = 0.0
        self.error_history[rows] = 0.0
        self.action_history[rows] = 0.0

    def features(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        """Features of stream 0 at this step from its state x and preview (preview + 1, ny) (advances the
        integral by this step's error)."""
        return self.batch_features(x[None], r_preview[None], self._stream0)[0]

    def action(self, out: np.ndarray) -> np.ndarray:
        """Stream 0's action in [-1, 1] for the policy output ``out`` (recorded as its previous action)."""
        return self.batch_action(np.asarray(out, float).reshape(1, -1), self._stream0)[0]

    def batch_features(self, X: np.ndarray, R: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Features (len(X), dim) of the streams ``rows`` (default: all n, in order) from their states X
        (b, nx) and previews R (b, preview + 1, ny); advances their integrals."""
        rows = slice(None) if rows is None else rows
        e = R[:, self._steps] - X[:, self.task.output_index][:, None, :]
        parts = [X / self._state_scale, (e / self.spec.error_scale).reshape(len(X), -1)]
        if self.spec.integral_time:
            clip = self.spec.integral_clip
            integral = np.clip(self.integral[rows] + self._gain * e[:, 0], -clip, clip)
            self.integral[rows] = integral
            parts.append(integral)
        if self.spec.previous_action:
            parts.append(self.last_action[rows])
        if self.spec.history:
            past = self.error_history[rows].copy()  # a copy: the parts are joined after the update below
            parts += [past.reshape(len(X), -1), self.action_history[rows].reshape(len(X), -1)]
            self.error_history[rows] = np.concatenate((e[:, :1] / self.spec.error_scale, past[:, :-1]), axis=1)
        return np.clip(np.concatenate(parts, axis=1), -FEATURE_CLIP, FEATURE_CLIP).astype(np.float32)

    def batch_action(self, out: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """The actions (b, nu) in [-1, 1] of the streams ``rows`` (default: all) for the policy outputs
        ``out`` (b, nu): the outputs clipped, or with ``increment`` the previous actions plus increment x the
        clipped outputs, clipped. Recorded as the streams' previous actions."""
        rows = slice(None) if rows is None else rows
        a = np.clip(np.asarray(out, np.float64), -1.0, 1.0)
        if self.spec.increment is not None:
            a = np.clip(self.last_action[rows] + self.spec.increment * a, -1.0, 1.0)
        if self.spec.history:
            past = self.action_history[rows]
            self.action_history[rows] = np.concatenate((self.last_action[rows][:, None], past[:, :-1]), axis=1)
        self.last_action[rows] = a
        return a


@dataclass(frozen=True)
class ObsNormalization:
    """A frozen copy of SB3's ``VecNormalize`` observation statistics (saved with a model trained with
    ``normalize=True``): ``clip((f - mean) / sqrt(var + epsilon), -clip, clip)``, as float32, exactly as
    ``VecNormalize.normalize_obs`` computes it."""

    mean: tuple[float, ...]
    var: tuple[float, ...]
    clip: float
    epsilon: float

    @classmethod
    def of(cls, vec_normalize: Any) -> ObsNormalization:
        rms = vec_normalize.obs_rms
        return cls(
            tuple(map(float, rms.mean)),
            tuple(map(float, rms.var)),
            float(vec_normalize.clip_obs),
            float(vec_normalize.epsilon),
        )

    @classmethod
    def from_json(cls, data: dict[str, Any] | None) -> ObsNormalization | None:
        return None if data is None else cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def __call__(self, f: np.ndarray) -> np.ndarray:
        mean, var = np.asarray(self.mean), np.asarray(self.var)
        return np.clip((f - mean) / np.sqrt(var + self.epsilon), -self.clip, self.clip).astype(np.float32)
