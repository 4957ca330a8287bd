"""The native batched tracking env: N envs of one plant stepped together by one compiled kernel.

``gym.make_vec(id, num_envs=N)`` builds it for every nmpc_gym id (its ``vector_entry_point``); an own plant
registered with ``nmpc_gym.register_plant_env`` gets one too. Env i of a batch reset with ``seed`` is, step
for step and bit for bit, the single env reset with ``seed + i`` (tests/test_vector.py pins it against single
envs and Gymnasium's ``SyncVectorEnv``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from numba import njit
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from nmpc_gym import realism, references, streams, validation
from nmpc_gym.dynamics import Model
from nmpc_gym.envs.base import DYNAMICS, TrackingEnv
from nmpc_gym.envs.step import StepRows, draw_rows
from nmpc_gym.envs.rendering import Canvas

# autoreset_mode: an AutoresetMode, its value ("NextStep") or its name in lower case ("next_step")
AUTORESET_MODES = {**{m.value: m for m in AutoresetMode}, **{m.name.lower(): m for m in AutoresetMode}}
COUNTERPART_TOLERANCE = 1e-9  # |x_truth - x_compiled| <= this (1 + |x|) over one period, else the batch refuses
COUNTERPART_SAMPLES = 32


class TrackingVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` tracking envs of one plant, stepped by one compiled kernel (no Python per env and step).

    ## Description
    The single env's task (``TrackingEnv``: the same plant, reference, preview, cost, limits, noise,
    disturbance, latency and randomisation), batched: one compiled call integrates every env's period
    (RK4 sub-steps, saturation, input disturbance, latency, stage cost, divergence) and builds its
    observation: the compiled step ``nmpc_gym.envs.step.period_step``, which the single env steps as a batch of one
    (a latency off the sub-steps splits the sub-step containing the switch). References (families and mixtures) and
    randomised params are drawn per env and per reset from that env's own generator, exactly as the single
    env draws them, so env i reset with ``seed`` is the single env reset with ``seed + i``, bit for bit. The
    batch steps the plant's compiled dynamics; where the single env's plant of truth is something else (the
    arm's Pinocchio model) the batch steps its compiled closed-form counterpart, and checks at construction
    that the two agree to 1e-9 over a period from random states (a plant or URDF without such a counterpart
    is refused, never replaced silently). With ``realism`` (a rig, ``nmpc_gym.realism``) each env's rig is drawn
    at its resets and its jitter per step from its own generator: env i is the single env seeded seed + i, bit for
    bit.

    ## Action Space
    ``Box(-u_max, u_max, (num_envs, nu), float64)``: one input vector per env, saturated as in the single env.

    ## Observation Space
    ``Box((num_envs, obs_dim), float64)``: row i is env i's observation in the single env's layout (state,
    then the reference preview; ``task`` describes it).

    ## Rewards
    Row-wise the single env's reward, minus the stage cost.

    ## Starting State
    As the single env; ``reset(seed=s)`` seeds env i with ``s + i`` (or pass a list of seeds),
    ``options={"reset_mask": mask}`` resets only some envs, ``options={"initial_state": x0}`` sets every
    reset env's state. A reset is one compiled call over the reset envs (``_reset_kernel``: initial state,
    mixture choice, family member, randomised params, first noise), NumPy's sin only for the sine-based tables;
    each env's generator is a row of an array (``nmpc_gym.streams``: ``np.random.default_rng(seed + i)``
    compiled, the same stream bit for bit), ``np_randoms`` gives copies of them as ``np.random.Generator``.

    ## Episode End
    Per env as the single env (truncation after ``duration``, termination on divergence). Envs reset
    themselves (``autoreset_mode``): "next_step" (Gymnasium's default: the step after an env ended returns
    its reset observation, reward 0, and ignores its action), "same_step" (the ending step returns the reset
    observation and puts the final one in ``infos["final_obs"]`` / ``infos["final_info"]``) or "disabled"
    (``reset(options={"reset_mask": ...})`` yourself).

    ## Arguments
    ``num_envs`` (>= 1), ``autoreset_mode``, and every keyword of the single env (validated by it), except
    that the latency is fixed (no ``set_latency``) and ``render_mode`` may only be None or "rgb_array"
    (``render()`` returns one frame per env). ``dynamics``: None (the compiled counterpart of the plant of
    truth, checked) or "compiled"; "truth" is refused where the plant of truth is not compiled (use
    ``gym.make_vec(..., vectorization_mode="sync")`` to step it per env).

    ## Infos
    A dict of arrays with the single env's keys ("state", "output", "reference", "time", "stage_cost",
    "saturated", "diverged"; "params" and "reference_name" for envs that reset in this call) and their
    ``_key`` masks, as ``SyncVectorEnv`` gives them.

    ## Version History
    * v0: initial version.
    """

    metadata: dict[str, Any] = {  # per class; an instance's adds its own autoreset mode and fps
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 50,
    }
    SINGLE: ClassVar[Callable[..., TrackingEnv]] = TrackingEnv

    def __init__(
        self,
        num_envs: int,
        *,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        single: Callable[..., TrackingEnv] | None = None,
        **env_kwargs: Any,
    ) -> None:
        self.num_envs = validation.integer("num_envs", num_envs, minimum=1)
        mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AUTORESET_MODES.get(autoreset_mode)
        if mode is None:
            raise ValueError(
                f"autoreset_mode must be an AutoresetMode or one of {list(AUTORESET_MODES)}, got {autoreset_mode!r}"
            )
        if env_kwargs.get("render_mode") not in (None, "rgb_array"):
            raise ValueError(f"render_mode of a batch must be None or 'rgb_array', got {env_kwargs['render_mode']!r}")
        dynamics = env_kwargs.pop("dynamics", None)
        proto = (self.SINGLE if single is None else single)(**env_kwargs)  # validates every keyword as gym.make
        if not isinstance(proto, TrackingEnv):
            raise ValueError(f"single must build a TrackingEnv, got {type(proto).__name__}")
        self._check_dynamics(proto, dynamics)
        self.single_env = proto  # the single env whose task the batch runs (its draws, validation and drawing)
        self.task = proto.task
        self.dt, self.n_steps, self.latency = proto.dt, proto.n_steps, proto.latency
        self.autoreset_mode = mode
        self.render_mode = proto.render_mode
        self.metadata = {**self.metadata, "autoreset_mode": mode, "render_fps": proto.metadata["render_fps"]}
        self.single_observation_space = proto.observation_space
        self.single_action_space = proto.action_space
        self.observation_space = batch_space(proto.observation_space, self.num_envs)
        self.action_space = batch_space(proto.action_space, self.num_envs)
        self.closed = False

        n, task = self.num_envs, self.task
        self._X = np.zeros((n, task.nx))
        self._ref = np.zeros((n, (proto.n_steps + task.preview + 1) * task.ny))
        self._P = np.tile(proto.nominal_params.to_array(), (n, 1))
        self._names, self._cdf, self._codes, self._tables = self._reference_plan(proto)
        self._name_index = np.zeros(n, dtype=np.int64)  # env i's reference: self._names[self._name_index[i]]
        fields = proto.plant.params_type.field_names()
        self._rand_index = np.array([fields.index(k) for k in proto.randomize], dtype=np.int64)
        self._rand_low = np.array([lo for lo, _ in proto.randomize.values()], dtype=np.float64)
        self._rand_high = np.array([hi for _, hi in proto.randomize.values()], dtype=np.float64)
        self._nominal_p = proto.nominal_params.to_array()
        self._x_range = np.asarray(proto.initial_state_range, dtype=np.float64)
        self._nominal_x = np.array(proto.plant.nominal_state, dtype=np.float64)
        self._S = np.zeros((n, streams.ROW), dtype=np.uint64)  # env i's generator (np.random.default_rng(seed))
        self._seeded = np.zeros(n, dtype=np.bool_)  # whether env i's generator was seeded yet
        self._all = np.ones(n, dtype=np.bool_)
        self._started = np.zeros(n, dtype=np.bool_)
        self._needs_reset = np.zeros(n, dtype=np.bool_)
        self._all_started = False
        self._u_max, self._x_limit = task.u_max, proto._x_limit
        # each env's constant input disturbance (drawn per episode with disturbance_range)
        self._dist = np.tile(proto.input_disturbance if proto._disturbed else np.zeros(task.nu), (n, 1))
        self._dist_base, self._dist_range = proto.input_disturbance, proto._dist_range * (proto.disturbance_range > 0)
        self._noisy = proto._noisy
        self._rig = rig = StepRows(n, proto)
        self._K, self._Z = rig.K, rig.Z  # each env's period (a view) and per-step draws
        self._rig_draw = (rig.base, rig.slots, rig.low, rig.high, rig.kinds)
        # compiled (or loaded from numba's cache) now, not in the first step
        self._step_rows(np.zeros((n, task.nu)), np.zeros(n, dtype=np.bool_))
        self._observe(np.zeros(n, dtype=np.bool_))
        self._draw(np.zeros(0, dtype=np.int64), None, None)  # the reset's draws too
        for name in references.SIN_FAMILIES:  # and the compiled parts of their tables
            if references.FAMILY_CODES[name] in self._codes:
                references.tabulate_members(name, proto._t, proto.plant.references, np.zeros((1, 6 * task.ny)))

    @staticmethod
    def _check_dynamics(env: TrackingEnv, dynamics: str | None) -> None:
        """The batch steps the compiled model: refuse where it is not the single env's plant of truth."""
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {list(DYNAMICS)}, got {dynamics!r}")
        if dynamics == "compiled":
            return
        truth = env._make_truth(env.dt, env.task.substeps)
        name = type(truth).__name__
        if dynamics == "truth" and not isinstance(truth, Model):
            raise ValueError(
                f"the batched env steps compiled dynamics only; the plant of truth of {env.plant.name!r} "
                f"is a {name}: pass dynamics=None to step its compiled counterpart (checked to "
                f"{COUNTERPART_TOLERANCE:g}), or gym.make_vec(..., vectorization_mode='sync') to step "
                f"the {name} per env"
            )
        model = Model(env.plant, env.params, env.dt, env.task.substeps)
        rng = np.random.default_rng(0)
        span = np.maximum(np.asarray(env.initial_state_range), 0.05 * env._x_limit)
        worst = 0.0
        for _ in range(COUNTERPART_SAMPLES):
            x = np.asarray(env.plant.nominal_state) + rng.uniform(-1.0, 1.0, env.task.nx) * span
            u = rng.uniform(-1.0, 1.0, env.task.nu) * env.task.u_max
            a, b = truth.step(x, u), model.step(x, u)
            worst = max(worst, float(np.max(np.abs(a - b) / (1.0 + np.abs(a)))))
        if not worst <= COUNTERPART_TOLERANCE:
            raise ValueError(
                f"the batched env steps the compiled dynamics of {env.plant.name!r}, but they differ from "
                f"its plant of truth (a {name}) by {worst:.3g} (relative, over one period; tolerance "
                f"{COUNTERPART_TOLERANCE:g}): this model has no compiled counterpart. Use "
                "gym.make_vec(..., vectorization_mode='sync') to step it per env"
            )

    # -- Gymnasium VectorEnv API -------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every env (or those of ``options["reset_mask"]``); env i gets ``seed + i`` or ``seed[i]``."""
        self._check_open()
        n = self.num_envs
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = self._all
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({n},) with a True entry, got {mask!r}"
            )
        seeds = self._seeds(seed)
        if isinstance(seed, int) and not isinstance(seed, bool):
            super().reset(seed=seed)
        rows = np.flatnonzero(mask)
        self._fresh_outputs()  # never write into arrays a step returned
        self._reset_rows(rows, seeds, options)
        self._observe(self._all)  # the others' observations again, from their state and last noise draw
        self._needs_reset[rows] = False
        return self._obs, self._reset_infos(rows)

    def step(self, actions: np.ndarray):
        """One period of every env (see the class docstring for autoreset)."""
        self._check_open()
        if not self._all_started:
            raise gym.error.ResetNeeded(
                f"envs {np.flatnonzero(~self._started)[:10].tolist()} were never reset: call reset() before step()"
            )
        U = self._check_actions(actions)
        mode = self.autoreset_mode
        resetting = self._needs_reset.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        if mode == AutoresetMode.DISABLED and np.count_nonzero(self._needs_reset):
            raise gym.error.ResetNeeded(
                f"envs {np.flatnonzero(self._needs_reset)[:10].tolist()} have ended; with "
                "autoreset_mode='disabled' reset them with reset(options={'reset_mask': mask})"
            )
        any_resetting = bool(np.count_nonzero(resetting) > 0)
        self._step_rows(U, ~resetting)
        rewards = -self._cost
        terminated, truncated = self._div.copy(), self._trunc.copy()
        if any_resetting:  # not stepped: reward 0, not ended
            rewards[resetting], terminated[resetting], truncated[resetting] = 0.0, False, False
        done = terminated | truncated
        infos: dict[str, Any] = {}
        if mode == AutoresetMode.SAME_STEP and np.count_nonzero(done):
            rows = np.flatnonzero(done)
            for i in rows:
                final = {"final_obs": self._obs[i].copy(), "final_info": self._env_info(i, reset=False)}
                infos = self._add_info(infos, final, int(i))
            resetting, any_resetting = done, True
        if any_resetting:
            self._reset_rows(np.flatnonzero(resetting), None, None)
            self._observe(resetting)
        self._needs_reset = done if mode != AutoresetMode.SAME_STEP else np.zeros(self.num_envs, bool)
        infos.update(self._step_infos())
        if any_resetting:
            infos.update(self._reset_extras(resetting))
        return self._obs, rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One rgb_array frame per env (the single env's drawing)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        plant, ny, frames = self.single_env.plant, self.task.ny, []
        for i in range(self.num_envs):
            params = self._params_of(i)
            canvas = Canvas(extent=plant.canvas_extent(params))
            k = min(int(self._K[i]), self._ref.shape[1] // ny - 1) * ny
            plant.draw(canvas, self._X[i], self._ref[i, k : k + ny], params)
            frames.append(canvas.image)
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        self.single_env.close()

    @property
    def np_randoms(self) -> tuple[np.random.Generator | None, ...]:
        """Each env's generator (what its resets and measurement noise draw from) as a ``np.random.Generator``
        in its current state, None before its first reset. The batch keeps its generators as rows of an array
        (``nmpc_gym.streams``): these are copies, drawing from them does not advance the env's stream."""
        return tuple(streams.generator(self._S[i]) if self._seeded[i] else None for i in range(self.num_envs))

    # -- internals ---------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self.closed:
            raise gym.error.ClosedEnvironmentError("this batched env is closed; make a new one")

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        n = self.num_envs
        if seed is None:
            return [None] * n
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            if seed < 0:
                raise ValueError(
                    f"seed must be an integer >= 0 (env i gets seed + i), a list of {n} such seeds or "
                    f"None, got {seed!r}"
                )
            return [int(seed) + i for i in range(n)]
        if isinstance(seed, (str, bytes)) or not isinstance(seed, Sequence):
            raise ValueError(f"seed must be an integer >= 0, a list of {n} seeds or None, got {seed!r}")
        if len(seed) != n:
            raise ValueError(f"a list of seeds needs one per env ({n}), got {len(seed)}")
        for i, s in enumerate(seed):
            if s is not None and not (isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0):
                raise ValueError(f"seed[{i}] must be an integer >= 0 or None, got {s!r}")
        return [None if s is None else int(s) for s in seed]

    def _check_actions(self, actions: Any) -> np.ndarray:
        U = np.asarray(actions)
        shape = (self.num_envs, self.task.nu)
        inputs = list(self.single_env.plant.input_names)
        if U.dtype.kind not in validation.REAL_KINDS:
            raise ValueError(
                f"actions must hold real numbers, shape {shape} (num_envs, inputs {inputs}), got dtype {U.dtype}"
            )
        if U.shape != shape:
            raise ValueError(f"actions must have shape {shape} (num_envs, inputs {inputs}), got shape {U.shape}")
        U = np.ascontiguousarray(U, dtype=np.float64)
        if np.count_nonzero(np.isfinite(U)) != U.size:
            bad = np.flatnonzero(~np.isfinite(U).all(axis=1))
            raise ValueError(
                f"actions must be finite; env {int(bad[0])} got {U[bad[0]].tolist()} "
                f"({len(bad)} env(s) with non-finite actions: {bad[:10].tolist()})"
            )
        return U

    def _step_rows(self, U: np.ndarray, active: np.ndarray) -> None:
        """Step and observe the active envs into fresh observation, output and flag arrays (what ``step`` returns;
        the envs that reset fill their rows): each env's per-step draws, then the compiled step
        (nmpc_gym.envs.step)."""
        self._draw_step(active)
        n = self.num_envs
        self._obs, flags = np.empty((n, self.task.obs_dim)), np.empty((n, 4))
        self._rig.step(self._X, U, self._P, self._ref, self._dist, active=active, obs=self._obs, flags=flags)
        # every row a call returns is written: by the step (stepped envs) or by _reset_rows (reset ones)
        self._cost, self._sat, self._div, self._trunc = (
            flags[:, 0].copy(),
            flags[:, 1] > 0,
            flags[:, 2] > 0,
            flags[:, 3] > 0,
        )

    def _fresh_outputs(self) -> None:
        """New arrays for what a reset returns (observations, cost and flags): never write into a step's."""
        n = self.num_envs
        self._obs = np.empty((n, self.task.obs_dim))
        self._cost, self._sat = np.zeros(n), np.zeros(n, dtype=np.bool_)
        self._div, self._trunc = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)

    @property
    def _y(self) -> np.ndarray:
        """Each env's measured outputs (in its observation)."""
        return self._obs[:, self.task.output_index]

    def _observe(self, rows: np.ndarray) -> None:
        """(Re)build the observations of the envs of the bool mask ``rows`` from their last measurement."""
        self._rig.observe(rows, self._ref, self._obs)

    def _reset_rows(self, rows: np.ndarray, seeds: list[int | None] | None, options: dict[str, Any] | None) -> None:
        """Start new episodes in ``rows`` (indices): the single env's reset draws, from each env's generator, in one
        compiled call (the caller observes them)."""
        x0 = self.single_env.initial_state_option(options)
        self._draw(rows, seeds, None if x0 is None else np.ascontiguousarray(x0, dtype=np.float64))
        self._K[rows] = 0
        self._cost[rows], self._sat[rows], self._div[rows], self._trunc[rows] = 0.0, False, False, False
        self._started[rows] = True
        self._all_started = bool(self._started.all())

    def _draw(self, rows: np.ndarray, seeds: list[int | None] | None, x0: np.ndarray | None) -> None:
        """The reset draws of ``rows`` (``_reset_kernel``), their generators (re)seeded where ``seeds`` gives a
        seed or they have none yet, then the tables of the sine-based members (NumPy's sin) and their limits."""
        proto, ny, m = self.single_env, self.task.ny, len(rows)
        keep = self._seeded[rows] if seeds is None else np.array([seeds[i] is None for i in rows], dtype=np.bool_)
        reseed = ~(keep & self._seeded[rows])
        fresh = np.flatnonzero(reseed)
        w, c = streams.entropy_words([None if seeds is None else seeds[rows[k]] for k in fresh])
        words, counts = np.zeros((m, w.shape[1]), dtype=np.uint64), np.ones(m, dtype=np.int64)
        words[fresh], counts[fresh] = w, c
        drawn = np.zeros((m, 6 * ny))
        profile = proto.plant.references
        op, amp = np.array(profile.operating_point, float), np.array(profile.amplitude, float)
        seeding = (rows, reseed, words, counts)
        start = (self._nominal_x, self._x_range, np.zeros(self.task.nx) if x0 is None else x0, x0 is None)
        reference = (self._cdf, self._codes, self._tables, proto._t, op, amp, np.array(profile.start, float),
                     np.array(profile.step_size, float), float(profile.sine_frequency), proto._r_limit)  # fmt: skip
        plant = (self._rand_index, self._rand_low, self._rand_high, self._nominal_p, self._dist_base, self._dist_range)
        bad = _reset_kernel(self._S, self._X, self._ref, self._name_index, drawn, self._P, self._dist, self._rig.R,
                            self._Z, self._noisy, seeding, start, reference, plant, self._rig_draw)  # fmt: skip
        self._seeded[rows] = True
        self._start_rig_rows(rows)
        codes = self._codes[self._name_index[rows]]
        for name in references.SIN_FAMILIES:
            sel = np.flatnonzero(codes == references.FAMILY_CODES[name])
            if len(sel):
                tables = references.tabulate_members(name, proto._t, profile, drawn[sel])
                self._ref[rows[sel]] = tables
                bad[sel] = np.any(np.abs(tables.reshape(len(sel), -1, ny)) > proto._r_limit, axis=(1, 2))
        if np.count_nonzero(bad):
            proto._check_reference_limits(self._ref[rows[np.flatnonzero(bad)[0]]].reshape(-1, ny))  # raises

    def _draw_step(self, active: np.ndarray) -> None:
        """The per-step draws of the envs of the bool mask ``active`` from their generators (``step.draw_rows``)."""
        draw_rows(self._S, active, self._rig.R, self._Z, self._noisy)

    def _start_rig_rows(self, rows: np.ndarray) -> None:
        """The compiled step's state of a new episode for the envs ``rows`` (indices), and their first measurement."""
        self._rig.start(rows, self._X)

    @staticmethod
    def _reference_plan(proto: TrackingEnv) -> tuple[tuple[str | None, ...], np.ndarray, np.ndarray, np.ndarray]:
        """(names, cdf, codes, tables) of the references a reset draws from: a mixture's names and the cdf its
        choice searches (empty: one reference, no draw), each name's family code (``references.FAMILY_CODES``)
        or ``references.TABLE`` with its table (a fixed reference: tabulated once, it draws nothing)."""
        size = len(proto._t) * proto.task.ny
        names: tuple[str | None, ...]
        if proto._mixture is not None:
            names, probs = proto._mixture
            cdf = probs.cumsum()
            cdf /= cdf[-1]  # as Generator.choice(p=probs)
        else:
            names, cdf = (proto.reference_name,), np.zeros(0)
        codes = np.full(len(names), references.TABLE, dtype=np.int64)
        tables = np.zeros((len(names), size))
        for k, name in enumerate(names):
            if name in references.FAMILY_CODES:
                codes[k] = references.FAMILY_CODES[name]
            elif name is None:  # a callable or samples
                tables[k] = np.ascontiguousarray(proto._fixed_ref).reshape(-1)
            else:
                r = references.build_reference(
                    name, proto._t, proto.plant.references, np.random.default_rng(0), proto._paths
                )
                tables[k] = np.ascontiguousarray(r).reshape(-1)
        return names, cdf, codes, tables

    def _params_of(self, i: int | np.integer) -> Any:
        """Env i's true params (its randomised ones, as the single env builds them, or the nominal ones)."""
        proto = self.single_env
        if not proto.randomize:
            return proto.nominal_params
        fields = proto.plant.params_type.field_names()
        return dataclasses.replace(proto.nominal_params, **{fields[j]: float(self._P[i, j]) for j in self._rand_index})

    def _env_info(self, i: int | np.integer, reset: bool) -> dict[str, Any]:
        """Env i's info as the single env gives it (reset or step)."""
        ny, nx = self.task.ny, self.task.nx
        info = {
            "state": self._X[i].copy(),
            "output": self._y[i].copy(),
            "reference": self._obs[i, nx : nx + ny].copy(),
            "time": int(self._K[i]) * self.dt,
            "stage_cost": float(self._cost[i]),
            "saturated": bool(self._sat[i]),
            "diverged": bool(self._div[i]),
        }
        if reset:
            info["params"] = dataclasses.asdict(self._params_of(i))
            if self.single_env.disturbance_range:
                info["input_disturbance"] = self._dist[i].copy()
            info["reference_name"] = self._names[self._name_index[i]]
        return info

    def _reset_infos(self, rows: np.ndarray) -> dict[str, Any]:
        """The infos of a reset of ``rows`` (indices) as ``VectorEnv._add_info`` builds them from the single envs'
        (zeros / None and False masks elsewhere), built for all rows at once."""
        nx, ny = self.task.nx, self.task.ny
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[rows] = True
        column = mask[:, None]
        values = {
            "state": np.where(column, self._X, 0.0),
            "output": np.where(column, self._y, 0.0),
            "reference": np.where(column, self._obs[:, nx : nx + ny], 0.0),
            "time": np.where(mask, self._K * self.dt, 0.0),
            "stage_cost": np.where(mask, self._cost, 0.0),
            "saturated": np.where(mask, self._sat, False),
            "diverged": np.where(mask, self._div, False),
        }
        infos: dict[str, Any] = {}
        for key, value in values.items():
            infos[key], infos[f"_{key}"] = value, mask.copy()
        infos.update(self._reset_extras(mask))
        return infos

    def _step_infos(self) -> dict[str, Any]:
        """The per-step info arrays of every env (fresh), with their masks."""
        nx, ny = self.task.nx, self.task.ny
        infos = {
            "state": self._X.copy(),
            "output": self._y,
            "reference": self._obs[:, nx : nx + ny].copy(),
            "time": self._K * self.dt,
            "stage_cost": self._cost,
            "saturated": self._sat,
            "diverged": self._div,
        }
        infos.update({f"_{key}": self._all.copy() for key in list(infos)})
        return infos

    def _reset_extras(self, rows: np.ndarray) -> dict[str, Any]:
        """The reset-only infos ("params", "reference_name") of the envs of the bool mask ``rows``, as
        ``VectorEnv._add_info`` builds them (zeros / None and False masks elsewhere)."""
        values = np.where(rows[:, None], self._P, 0.0).T.copy()  # one contiguous row per field
        params: dict[str, Any] = {}
        for j, name in enumerate(self.single_env.plant.params_type.field_names()):
            params[name], params[f"_{name}"] = values[j], rows.copy()
        names = np.full(self.num_envs, None, dtype=object)
        names[rows] = np.array(self._names, dtype=object)[self._name_index[rows]]
        extras = {"params": params, "_params": rows.copy(), "reference_name": names, "_reference_name": rows.copy()}
        if self.single_env.disturbance_range:
            extras["input_disturbance"] = np.where(rows[:, None], self._dist, 0.0)
            extras["_input_disturbance"] = rows.copy()
        if (
            self.single_env.rig_plan is not None
        ):  # the rig of each env that reset, field by field (a per-joint field: one column each)
            rigs = [dataclasses.asdict(self._rig.realism(i)) if rows[i] else None for i in range(self.num_envs)]
            drawn: dict[str, Any] = {}
            for name in realism.FIELDS:
                column = [r[name] if r is not None else None for r in rigs]
                drawn[name], drawn[f"_{name}"] = np.array(column, dtype=object), rows.copy()
            extras.update({"realism": drawn, "_realism": rows.copy()})
        return extras


class PerEnvResetVectorEnv(TrackingVectorEnv):
    """The batch with the reset path it had before its resets were compiled: one ``np.random.Generator`` per env
    (Gymnasium's ``seeding.np_random``), the single env's ``sample_episode`` and the first observation's noise
    drawn per env in Python, and the reset infos gathered per env with ``VectorEnv._add_info``.

    Kept as the independent reference of the compiled resets (tests/test_vector.py checks the two equal bit for
    bit; ``experiments/benchmark --only resets`` times them in the same run), not registered anywhere.
    """

    def __init__(self, num_envs: int, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        if self.single_env.rig_plan is not None:
            raise ValueError("PerEnvResetVectorEnv is the reference of the ideal resets; it takes no realism")
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs

    @property
    def np_randoms(self) -> tuple[np.random.Generator | None, ...]:
        """Each env's generator itself."""
        return tuple(self._rngs)

    def _reset_rows(self, rows: np.ndarray, seeds: list[int | None] | None, options: dict[str, Any] | None) -> None:
        randomized = bool(self.single_env.randomize)
        for i in rows:
            s = None if seeds is None else seeds[i]
            rng = self._rngs[i]
            if s is not None or rng is None:
                rng = self._rngs[i] = seeding.np_random(s)[0]
            self._X[i], name, self._ref[i], params, self._dist[i] = self.single_env.sample_episode(rng, options)
            self._name_index[i] = self._names.index(name)
            if randomized:
                self._P[i] = params.to_array()
            self._K[i] = 0
            if self._noisy:
                self._Z[i, : self.task.nx] = rng.standard_normal(self.task.nx)
        self._rig.R[rows] = self._rig.base
        self._start_rig_rows(np.asarray(rows, dtype=np.int64))
        self._cost[rows], self._sat[rows], self._div[rows], self._trunc[rows] = 0.0, False, False, False
        self._started[rows] = True
        self._all_started = bool(self._started.all())

    def _draw_step(self, active: np.ndarray) -> None:
        if not self._noisy:
            return
        for i in np.flatnonzero(active):
            rng = self._rngs[i]
            assert rng is not None  # every env was reset (seeded) before it steps
            self._Z[i, : self.task.nx] = rng.standard_normal(self.task.nx)

    def _reset_infos(self, rows: np.ndarray) -> dict[str, Any]:
        infos: dict[str, Any] = {}
        for i in rows:
            infos = self._add_info(infos, self._env_info(i, reset=True), int(i))
        return infos


@njit(cache=True)
def _reset_kernel(S, X, ref, name_index, drawn, P, D, R, Z, noisy, seeding, start_plan, reference, plant, rig):
    """Every draw of a reset of the envs ``rows``, in the single env's order (``TrackingEnv.sample_episode``, then
    the first observation's noise), from each env's generator row of ``S`` (``nmpc_gym.streams``): seed the rows
    of ``reseed`` from their entropy words; the initial state (or ``x0``); the mixture's reference (cdf
    searched with one ``random()``, as ``Generator.choice(p=...)``); its member (``references.draw_member``, or
    the fixed table of code TABLE); the randomised params (one U(low, high) factor per field, in order); the input
    disturbance (``D[i] = dist_base + U(-1, 1) dist_range`` per input, with a disturbance range); the rig
    (``R[i]``: ``rig_base`` with each ranged slot drawn, ``realism.draw_value``; none without a rig); the
    measurement noise. Returns, per row, whether its reference leaves +-``r_limit``.

    The plans, as tuples: ``seeding`` = (rows, reseed, words, counts); ``start_plan`` = (nominal_x, x_range, x0,
    draw_x0); ``reference`` = (cdf, codes, tables, t, op, amp, start, step_size, sine_frequency, r_limit); ``plant``
    = (rand_index, rand_low, rand_high, nominal_p, dist_base, dist_range); ``rig`` = (rig_base, rig_slots,
    rig_low, rig_high, rig_kinds)."""
    rows, reseed, words, counts = seeding
    nominal_x, x_range, x0, draw_x0 = start_plan
    cdf, codes, tables, t, op, amp, start, step_size, sine_frequency, r_limit = reference
    rand_index, rand_low, rand_high, nominal_p, dist_base, dist_range = plant
    rig_base, rig_slots, rig_low, rig_high, rig_kinds = rig
    nx, ny, n_t = X.shape[1], op.shape[0], t.shape[0]
    bad = np.zeros(rows.shape[0], dtype=np.bool_)
    for k in range(rows.shape[0]):
        i = rows[k]
        if reseed[k]:
            streams.seed_row(S, i, words[k], counts[k])
        for j in range(nx):
            X[i, j] = nominal_x[j] + streams.uniform(S, i, -1.0, 1.0) * x_range[j] if draw_x0 else x0[j]
        m = 0
        if cdf.shape[0] > 0:
            m = np.searchsorted(cdf, streams.random(S, i), side="right")
        name_index[i] = m
        if codes[m] == references.TABLE:
            ref[i] = tables[m]
        else:
            references.draw_member(S, i, codes[m], t, op, amp, start, step_size, sine_frequency, ref[i], drawn[k])
        for j in range(rand_index.shape[0]):
            f = streams.uniform(S, i, rand_low[j], rand_high[j])
            P[i, rand_index[j]] = f * nominal_p[rand_index[j]]
        if np.any(dist_range > 0.0):
            for j in range(D.shape[1]):
                D[i, j] = dist_base[j] + streams.uniform(S, i, -1.0, 1.0) * dist_range[j]
        if rig_base.shape[0] > 0:
            for j in range(rig_base.shape[0]):
                R[i, j] = rig_base[j]
            for j in range(rig_slots.shape[0]):
                R[i, rig_slots[j]] = realism.draw_value(streams.random(S, i), rig_low[j], rig_high[j], rig_kinds[j])
        if noisy:
            for j in range(nx):
                Z[i, j] = streams.standard_normal(S, i)
        for q in range(n_t * ny):
            if not abs(ref[i, q]) <= r_limit[q % ny]:
                bad[k] = True
    return bad
