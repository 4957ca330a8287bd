"""What an evaluation runs: a ``Variant`` (an agent and its conditions) and the ``EvalConfig`` matrix.

Both are frozen values with the same two serial forms: ``to_dict`` / ``from_dict`` (a JSON-able dict) and
``to_json`` / ``from_json`` (that dict as a JSON string). The run directory stores these forms, and rows are
matched back to variants through them, never by parsing a display name.

Vocabulary (docs/evaluation.md): ``latency`` is always a float in seconds (as ``gym.make``'s keyword), and
``measured_latency`` a bool (each input applied after the agent's measured act() time instead);
``mismatch`` is a factor on the agents' prediction model, ``plant_factors`` the true plant's.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

from nmpc_gym import validation

# fields left out of a variant's JSON at their default: a variant that does not set them has the same JSON form
# (and so the same key in a run directory) as one without those fields
_OMITTED_AT_DEFAULT = {"preview": None, "env_options": (), "measured_latency": None, "model_values": ()}


def check_latency(owner: str, latency: Any, measured_latency: Any) -> tuple[float, bool]:
    """``(latency [s], measured_latency)`` validated: a finite float >= 0 and a bool, not both set."""
    latency = validation.real(f"{owner}: latency", latency, nonneg=True)
    measured = validation.boolean(f"{owner}: measured_latency", measured_latency)
    if measured and latency != 0.0:
        raise ValueError(
            f"{owner}: measured_latency=True applies each input after the measured act() time, which replaces "
            f"a fixed latency; got latency={latency!r} too (leave it at 0)"
        )
    return latency, measured


@dataclass(frozen=True)
class Variant:
    """An agent and the conditions it is evaluated under (one column of the evaluation matrix).

    Attributes:
        agent: agent name for the factory (e.g. "nmpc").
        options: agent options as (key, value) pairs.
        mismatch: factor on one parameter of the agent's prediction model (``mismatch_field``); 1.0 is a
            perfect model.
        mismatch_field: the model parameter ``mismatch`` scales; None: the plant's ``mismatch_field``
            (pendulum m, Van der Pol mu, arm m2).
        plant_factors: (field, factor) pairs applied to the *true* plant (the env's params); prediction
            models stay nominal (unless ``mismatch`` says otherwise). A field None is the plant's
            ``mismatch_field``.
        input_disturbance: constant input disturbance added to the plant input (env units).
        measurement_noise: std of the noise on the observed state.
        dt: control period [s]; None: the env's. The env's preview is scaled to keep its length in
            seconds and its integration sub-steps to keep their length (at least 1); the agent's horizons
            come from ``options`` (the sweep fills them in, see ``agents.horizon_options``).
        latency: the delay [s] from a measurement to the input computed from it (``gym.make``'s
            ``latency``), for this variant; None: the run's (``EvalConfig.latency``). A variant that sets
            ``latency`` or ``measured_latency`` sets its latency wholly (the other one at 0 s / False).
        label: display name; default derived from the fields.
        preview: the env's reference preview [samples]; None: the env's (the horizon sweep sets it where an
            agent's horizon is longer than the env's preview).
        env_options: further ``gym.make`` keywords as (key, value) pairs (JSON values), e.g.
            ``(("duration", 2.0),)``; they must not repeat a keyword the fields above set.
        measured_latency: True: each input is applied after the agent's measured act() time of its step
            (not bit-reproducible); None: the run's (``EvalConfig.measured_latency``).
        model_values: (field, value) pairs set in the agent's model params before ``mismatch`` scales its field:
            an identified model (e.g. the arm's rotor inertias ``(("J1", 0.3), ("J2", 0.15))``).
    """

    agent: str
    options: tuple[tuple[str, Any], ...] = ()
    mismatch: float = 1.0
    mismatch_field: str | None = None
    plant_factors: tuple[tuple[str | None, float], ...] = ()
    input_disturbance: float = 0.0
    measurement_noise: float = 0.0
    dt: float | None = None
    latency: float | None = None
    label: str | None = None
    preview: int | None = None
    env_options: tuple[tuple[str, Any], ...] = ()
    measured_latency: bool | None = None
    model_values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.own_latency:
            measured = False if self.measured_latency is None else self.measured_latency
            latency, _ = check_latency(
                f"variant {self.agent!r}", 0.0 if self.latency is None else self.latency, measured
            )
            if self.latency is not None:
                object.__setattr__(self, "latency", latency)

    @property
    def own_latency(self) -> bool:
        """The variant sets its own latency (``latency`` or ``measured_latency``), not the run's."""
        return self.latency is not None or self.measured_latency is not None

    @property
    def name(self) -> str:
        """The display name: ``label``, or one derived from the fields (it also keys the episode files)."""
        if self.label:
            return self.label
        parts = [self.agent] + [f"{k}={v}" for k, v in self.options]
        if self.mismatch != 1.0:
            parts.append(f"model {self.mismatch_field + ' ' if self.mismatch_field else ''}x{self.mismatch:g}")
        parts += [f"plant {k} x{f:g}" for k, f in self.plant_factors]
        if self.dt is not None:
            parts.append(f"dt {self.dt:g}")
        if self.own_latency:  # "latency fixed:T" / "latency measured" (part of the episode files' key)
            parts.append("latency measured" if self.measured_latency else f"latency fixed:{self.latency or 0.0:g}")
        if self.input_disturbance:
            parts.append(f"dist {self.input_disturbance:g}")
        if self.measurement_noise:
            parts.append(f"noise {self.measurement_noise:g}")
        if self.preview is not None:
            parts.append(f"preview {self.preview}")
        parts += [f"env {k}={v}" for k, v in self.env_options]
        parts += [f"model {k}={v:g}" for k, v in self.model_values]
        return " ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (pairs as lists), the fields of ``_OMITTED_AT_DEFAULT`` left out at their default."""
        d = dataclasses.asdict(self)
        for key, default in _OMITTED_AT_DEFAULT.items():
            if d[key] == default:
                del d[key]
        return json.loads(json.dumps(d, default=list))

    def to_json(self) -> str:
        """``to_dict`` as a JSON string (the ``spec`` column of metrics.csv)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Variant:
        """The inverse of ``to_dict``."""
        d = dict(d)
        for key in ("options", "env_options"):
            d[key] = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in d.get(key, ()))
        d["plant_factors"] = tuple(tuple(o) for o in d.get("plant_factors", ()))
        d["model_values"] = tuple((k, float(v)) for k, v in d.get("model_values", ()))
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> Variant:
        """The inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))


# only its conditions are read: nominal plant, no noise, no delay, the env's dt and preview
NOMINAL_CONDITIONS = Variant("(nominal conditions)")


@dataclass(frozen=True, init=False)
class EvalConfig:
    """The evaluation matrix: envs x references x seeds x variants.

    Attributes:
        envs: registered env ids.
        references: reference names of the envs (``env.reference_names``), or ``"module:function"``: a
            callable ``r(t)`` importable by that name (``scenario.resolve_reference``).
        seeds: episode seeds (integers >= 0).
        variants: the variants (agents with their conditions).
        duration: episode length [s]; None: each env's default.
        latency: the delay [s] from a measurement to the input computed from it (``gym.make``'s
            ``latency``); a variant's own overrides it.
        measured_latency: True: each input is applied after the agent's measured act() time of its step
            instead (not bit-reproducible; ``latency`` stays 0).
    """

    envs: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    variants: tuple[Variant, ...]
    duration: float | None = None
    latency: float = 0.0
    measured_latency: bool = False

    def __init__(
        self,
        envs: tuple[str, ...],
        references: tuple[str, ...],
        seeds: tuple[int, ...],
        variants: tuple[Variant, ...] | None = None,
        duration: float | None = None,
        latency: float = 0.0,
        measured_latency: bool = False,
    ) -> None:
        if variants is None:
            raise ValueError("EvalConfig needs variants= (a tuple of Variant)")
        latency, measured_latency = check_latency("EvalConfig", latency, measured_latency)
        for name, value in (("envs", envs), ("references", references), ("seeds", seeds), ("variants", variants)):
            object.__setattr__(self, name, tuple(value))
        object.__setattr__(self, "duration", duration)
        object.__setattr__(self, "latency", latency)
        object.__setattr__(self, "measured_latency", measured_latency)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form stored in run.json (a JSON-able dict)."""
        d = dataclasses.asdict(self)
        d["variants"] = [a.to_dict() for a in self.variants]
        return json.loads(json.dumps(d))

    def to_json(self) -> str:
        """``to_dict`` as a JSON string."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvalConfig:
        """The inverse of ``to_dict``."""
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown EvalConfig key(s) {unknown}; valid: {sorted(known)}")
        d["variants"] = tuple(Variant.from_dict(a) for a in d["variants"])
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> EvalConfig:
        """The inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))

    def jobs(self) -> list[tuple[str, str, int, Variant]]:
        """Every episode of the matrix as (env id, reference, seed, variant)."""
        return [(e, r, s, a) for e in self.envs for r in self.references for s in self.seeds for a in self.variants]


def latency_conditions(variant: Variant, config: EvalConfig) -> tuple[float, bool]:
    """``(latency [s], measured_latency)`` a variant runs with: its own if it sets one, else the run's."""
    if variant.own_latency:
        return (variant.latency or 0.0, bool(variant.measured_latency))
    return config.latency, config.measured_latency
