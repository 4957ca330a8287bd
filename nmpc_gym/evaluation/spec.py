"""What an evaluation runs: a ``Variant`` (an agent and its conditions) and the ``EvalConfig`` matrix.

Both are frozen values with one JSON form each (``Variant.to_dict`` / ``Variant.from_json``,
``EvalConfig.to_json``); the run directory stores these forms, and rows are matched back to variants
through them, never by parsing a display name.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

# fields left out of a variant's JSON at their default, so that variants written before the field existed
# read, name and key the same
_OMITTED_AT_DEFAULT = {"preview": None, "env_options": ()}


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
        latency: "0", "fixed:T" or "measured" for this variant; None: the run's ``EvalConfig.latency``.
        label: display name; default derived from the fields.
        preview: the env's reference preview [samples]; None: the env's (the horizon sweep sets it where an
            agent's horizon is longer than the env's preview).
        env_options: further ``gym.make`` keywords as (key, value) pairs (JSON values), e.g.
            ``(("duration", 2.0),)``; they must not repeat a keyword the fields above set.
    """

    agent: str
    options: tuple[tuple[str, Any], ...] = ()
    mismatch: float = 1.0
    mismatch_field: str | None = None
    plant_factors: tuple[tuple[str | None, float], ...] = ()
    input_disturbance: float = 0.0
    measurement_noise: float = 0.0
    dt: float | None = None
    latency: str | None = None
    label: str | None = None
    preview: int | None = None
    env_options: tuple[tuple[str, Any], ...] = ()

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
        if self.latency is not None:
            parts.append(f"latency {self.latency}")
        if self.input_disturbance:
            parts.append(f"dist {self.input_disturbance:g}")
        if self.measurement_noise:
            parts.append(f"noise {self.measurement_noise:g}")
        if self.preview is not None:
            parts.append(f"preview {self.preview}")
        parts += [f"env {k}={v}" for k, v in self.env_options]
        return " ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (pairs as lists), fields at their default left out where older variants lacked them."""
        d = dataclasses.asdict(self)
        for key, default in _OMITTED_AT_DEFAULT.items():
            if d[key] == default:
                del d[key]
        return json.loads(json.dumps(d, default=list))

    def to_json(self) -> str:
        """``to_dict`` as a string (the ``spec`` column of metrics.csv)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Variant:
        """The inverse of ``to_dict``."""
        d = dict(d)
        for key in ("options", "env_options"):
            d[key] = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in d.get(key, ()))
        d["plant_factors"] = tuple(tuple(o) for o in d.get("plant_factors", ()))
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> Variant:
        """The inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))


# only its conditions are read: nominal plant, no noise, no delay, the env's dt and preview
NOMINAL_CONDITIONS = Variant("(nominal conditions)")


@dataclass(frozen=True)
class EvalConfig:
    """The evaluation matrix: envs x references x seeds x variants.

    Attributes:
        envs: registered env ids.
        references: reference names of the envs (``env.reference_names``), or ``"module:function"``: a
            callable ``r(t)`` importable by that name (``scenario.resolve_reference``).
        seeds: episode seeds (integers >= 0).
        agents: the variants.
        duration: episode length [s]; None: each env's default.
        latency: "0", "fixed:T" (seconds) or "measured" (``parse_latency``); a variant's own overrides it.
    """

    envs: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    agents: tuple[Variant, ...]
    duration: float | None = None
    latency: str = "0"

    def to_json(self) -> dict[str, Any]:
        """The JSON form stored in run.json."""
        d = dataclasses.asdict(self)
        d["agents"] = [a.to_dict() for a in self.agents]
        return json.loads(json.dumps(d))

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> EvalConfig:
        """The inverse of ``to_json``."""
        d = dict(d)
        for key in ("envs", "references", "seeds"):
            d[key] = tuple(d[key])
        d["agents"] = tuple(Variant.from_dict(a) for a in d["agents"])
        return cls(**d)

    def jobs(self) -> list[tuple[str, str, int, Variant]]:
        """Every episode of the matrix as (env id, reference, seed, variant)."""
        return [(e, r, s, a) for e in self.envs for r in self.references for s in self.seeds for a in self.agents]


def parse_latency(text: str) -> tuple[str, float]:
    """("fixed", T) for "0" or "fixed:T" (T >= 0 seconds), ("measured", 0.0) for "measured"."""
    if text == "measured":
        return "measured", 0.0
    value = text.split(":", 1)[1] if text.startswith("fixed:") else text
    try:
        T = float(value)
    except ValueError:
        T = -1.0
    if text != "0" and not text.startswith("fixed:") or not T >= 0 or T == float("inf"):
        raise ValueError(
            f"latency must be '0', 'fixed:T' with T >= 0 seconds (e.g. 'fixed:0.003') or 'measured', got {text!r}"
        )
    return "fixed", T


def latency_of(variant: Variant, config: EvalConfig) -> tuple[str, float]:
    """The latency a variant runs with: its own, else the run's."""
    return parse_latency(config.latency if variant.latency is None else variant.latency)
