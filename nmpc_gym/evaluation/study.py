"""Studies: the evaluation matrix crossed with swept variables, described by one TOML file.

A study sweeps each variable on its own around the nominal conditions (one-at-a-time), every point
with the full set of envs x references x seeds. Variables:

- ``mismatch``: a factor on one field of the agents' prediction models (``field``; default the plant's
  ``mismatch_field``); applies to model-based agents, the true plant stays nominal (agents without a
  model are run at the nominal point only and drawn as flat lines);
- ``plant``: the same factor on the *true* plant, prediction models nominal (RL policies have no model to
  mismatch, so this is the axis on which they compare);
- ``dt``: the control period [s], with horizons constant in seconds (the prediction horizon is set in seconds
  anyway, the other spans by ``agents.horizon_options``), the env's preview constant in seconds; RL policies
  are trained for one period and are left out;
- ``horizon``: the prediction horizon [s], mapped to each agent's own option in control periods of the
  envs' nominal period (``agents.horizon_at``: nMPC's and PIDnMPC's N, SnMPC's Nu, the full NMPCs' N); every
  value must be a whole number of periods, and every point sets it explicitly. Each agent's nominal point is
  its default horizon on each plant (``agents.default_horizon_s``); in a study that sweeps only the horizon
  the swept points are the whole matrix of an agent with a horizon (no separate nominal run). Where a horizon
  is longer than the env's reference preview the preview is lengthened to cover it (every agent sees the
  reference over its whole horizon). Agents without a horizon (PID, RL) run at the nominal point only and are
  drawn flat;
- ``noise`` (measurement noise std), ``disturbance`` (constant input disturbance), ``latency`` [s]
  (``Variant.latency``, a fixed delay in seconds).

A study's own ``latency`` [s] (default 0) or ``measured_latency = true`` is the nominal latency of every
point (``EvalConfig.latency`` / ``measured_latency``).

Values are a list or ``"lo:hi:n"`` (n points; geometric for the factors ``mismatch`` and ``plant``,
linear otherwise). Example file::

    envs = ["nmpc_gym/VanDerPol-v0"]
    agents = ["nmpc", "snmpc", "pid", "sac"]
    references = ["sine", "irregular"]
    seeds = [0, 1, 2]

    [[sweep]]
    variable = "mismatch"
    field = "mu"
    values = "0.5:2.0:5"

    [[sweep]]
    variable = "dt"
    values = [0.02, 0.01, 0.005, 0.002, 0.001]
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nmpc_gym.evaluation.run_directory import ID_COLUMNS, config_columns
from nmpc_gym.evaluation.scenario import tracking_env
from nmpc_gym.evaluation.spec import EvalConfig, Variant, check_latency

VARIABLES = ("mismatch", "plant", "dt", "horizon", "noise", "disturbance", "latency")
FACTOR_VARIABLES = ("mismatch", "plant")
UNITS = {
    "mismatch": "model factor",
    "plant": "true-plant factor",
    "dt": "control period [s]",
    "horizon": "prediction horizon [s]",
    "noise": "measurement noise std",
    "disturbance": "input disturbance",
    "latency": "latency [s]",
}
# the nominal value of each variable; dt: the env's; latency: the study's; horizon: each agent's own default on
# each plant (``AgentCatalog.default_horizon_s``)
NOMINAL_VALUES = {"mismatch": 1.0, "plant": 1.0, "noise": 0.0, "disturbance": 0.0}
POSITIVE_VARIABLES = (*FACTOR_VARIABLES, "dt", "horizon")


class AgentCatalog(Protocol):
    """What a study asks about agents (the ``agents`` package is one): the harness knows no agent names."""

    def is_model_based(self, name: str) -> bool: ...

    def is_learned(self, name: str) -> bool: ...

    def horizon_options(self, name: str, factor: float) -> dict[str, Any]: ...

    def default_horizon_s(self, name: str, plant: Any = None) -> float | None: ...

    def horizon_at(self, name: str, seconds: float, dt: float) -> dict[str, Any]: ...


def parse_values(variable: str, values: Any) -> tuple[float, ...]:
    """A list of numbers, or "lo:hi:n" (geometric spacing for factors, linear otherwise)."""
    if isinstance(values, str):
        parts = values.split(":")
        try:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            if len(parts) != 3 or n < 2 or not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError
        except (ValueError, IndexError):
            raise ValueError(
                f"sweep values must be a list of numbers or 'lo:hi:n' with n >= 2, got {values!r}"
            ) from None
        if variable in FACTOR_VARIABLES:
            if lo <= 0 or hi <= 0:
                raise ValueError(f"{variable} factors must be > 0, got {values!r}")
            out = np.geomspace(lo, hi, n)
        else:
            out = np.linspace(lo, hi, n)
        return tuple(float(f"{v:.6g}") for v in out)
    if not isinstance(values, (list, tuple)) or not values:
        raise ValueError(f"sweep values must be a non-empty list of numbers or 'lo:hi:n', got {values!r}")
    numbers: list[float] = []
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ValueError(f"sweep values must be finite numbers, got {v!r} in {values!r}")
        numbers.append(float(v))
    return tuple(numbers)


@dataclass(frozen=True)
class Sweep:
    """One swept variable: its name, its values and (mismatch, plant) the params field."""

    variable: str
    values: tuple[float, ...]
    field: str | None = None

    def __post_init__(self) -> None:
        if self.variable not in VARIABLES:
            raise ValueError(f"unknown sweep variable {self.variable!r}; valid: {list(VARIABLES)}")
        object.__setattr__(self, "values", parse_values(self.variable, self.values))
        if self.field is not None and self.variable not in FACTOR_VARIABLES:
            raise ValueError(f"field= applies to {list(FACTOR_VARIABLES)}, not {self.variable!r}")
        bad = [v for v in self.values if (v <= 0 if self.variable in POSITIVE_VARIABLES else v < 0)]
        if bad:
            bound = "> 0" if self.variable in POSITIVE_VARIABLES else ">= 0"
            raise ValueError(f"{self.variable} values must be {bound}, got {bad}")

    @property
    def name(self) -> str:
        return f"{self.variable}_{self.field}" if self.field else self.variable

    @classmethod
    def parse(cls, text: str) -> Sweep:
        """From the command line: ``VARIABLE=VALUES``, ``mismatch.FIELD=...``, ``plant.FIELD=...``, or
        ``FIELD=...`` for a model mismatch of that field; VALUES a comma list or lo:hi:n."""
        if "=" not in text:
            raise ValueError(f"--sweep takes VARIABLE=VALUES (e.g. m2=0.5:2.0:7 or dt=0.02,0.01), got {text!r}")
        key, values = text.split("=", 1)
        variable, _, fld = key.partition(".")
        if variable not in VARIABLES:  # a bare field name: model mismatch of that field
            if "." in key or not key.isidentifier():
                raise ValueError(
                    f"unknown sweep variable {key!r}; valid: {list(VARIABLES)}, "
                    "or a params field name for a model mismatch (e.g. m2=0.5:2:5)"
                )
            variable, fld = "mismatch", key
        parsed: Any = values if values.count(":") == 2 else _floats(values)
        return cls(variable, parsed, fld or None)


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"sweep values must be numbers separated by commas or 'lo:hi:n', got {text!r}") from None


@dataclass(frozen=True)
class Study:
    """The evaluation matrix and the swept variables (``to_toml``/``from_toml`` round-trip).

    Attributes:
        envs: registered env ids.
        agents: agent names (each becomes the variants of the sweeps, ``variants``).
        references: reference names.
        seeds: episode seeds.
        sweeps: the swept variables.
        duration: episode length [s]; None: each env's default.
        metric: the metrics.csv column the curves show.
        latency: the nominal latency [s] (``EvalConfig.latency``).
        measured_latency: the nominal latency is each agent's measured act() time
            (``EvalConfig.measured_latency``).
    """

    envs: tuple[str, ...]
    agents: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    sweeps: tuple[Sweep, ...]
    duration: float | None = None
    metric: str = "nrmse_worst"
    latency: float = 0.0
    measured_latency: bool = False

    def __post_init__(self) -> None:
        kinds = {"envs": str, "agents": str, "references": str, "seeds": int, "sweeps": Sweep}
        for name, kind in kinds.items():
            value = getattr(self, name)
            if (
                not isinstance(value, (list, tuple))
                or not value
                or any(not isinstance(v, kind) or isinstance(v, bool) for v in value)
            ):
                raise ValueError(f"a study's {name} must be a non-empty list of {kind.__name__}, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        if not isinstance(self.metric, str):
            raise ValueError(f"metric must be a string (a metrics.csv column), got {self.metric!r}")
        latency, measured = check_latency("study", self.latency, self.measured_latency)
        object.__setattr__(self, "latency", latency)
        if self.duration is not None and (not isinstance(self.duration, (int, float)) or self.duration <= 0):
            raise ValueError(f"duration must be a number of seconds > 0, got {self.duration!r}")
        names = [s.name for s in self.sweeps]
        if len(set(names)) != len(names):
            raise ValueError(f"each variable is swept once per study, got {names}")

    # -- the matrix ------------------------------------------------------------------------------
    def variants(self, catalog: AgentCatalog) -> tuple[Variant, ...]:
        """Every agent at the nominal point, then each sweep's other points (see the module docstring)."""
        horizon_only = all(sw.variable == "horizon" for sw in self.sweeps)
        out = [Variant(a) for a in self.agents if not (horizon_only and catalog.default_horizon_s(a) is not None)]
        for sw in self.sweeps:
            if sw.variable == "horizon" and not any(catalog.default_horizon_s(a) is not None for a in self.agents):
                raise ValueError(
                    f"a horizon sweep needs an agent with a prediction horizon; none of {list(self.agents)} has one"
                )
            for agent in self.agents:
                for v in sw.values:
                    spec = self._variant(sw, agent, v, catalog)
                    if spec is not None and spec not in out:
                        out.append(spec)
        return tuple(out)

    def _variant(self, sw: Sweep, agent: str, v: float, catalog: AgentCatalog) -> Variant | None:
        if sw.variable == "dt":
            dt0 = self.nominal_dt()
            if catalog.is_learned(agent) or math.isclose(v, dt0):
                return None
            return Variant(agent, options=tuple(sorted(catalog.horizon_options(agent, dt0 / v).items())), dt=v)
        if sw.variable == "horizon":
            return self._horizon_variant(agent, v, catalog)
        if v == self.nominal(sw.variable):
            return None
        if sw.variable == "mismatch":
            return Variant(agent, mismatch=v, mismatch_field=sw.field) if catalog.is_model_based(agent) else None
        if sw.variable == "plant":
            return Variant(agent, plant_factors=((sw.field, v),))
        if sw.variable == "noise":
            return Variant(agent, measurement_noise=v)
        if sw.variable == "disturbance":
            return Variant(agent, input_disturbance=v)
        return Variant(agent, latency=v)

    def _horizon_variant(self, agent: str, seconds: float, catalog: AgentCatalog) -> Variant | None:
        """Agent at a horizon of ``seconds`` (None if it has no horizon), set explicitly (the default differs
        between plants); the preview is lengthened to the horizon where the envs' is shorter."""
        if catalog.default_horizon_s(agent) is None:
            return None
        dt0 = self.nominal_dt()
        try:
            options = catalog.horizon_at(agent, seconds, dt0)
        except ValueError as exc:
            raise ValueError(f"horizon sweep, value {seconds!r} for agent {agent!r}: {exc}") from None
        n = max(int(v) for v in options.values())
        previews = [tracking_env(e).task.preview for e in self.envs]
        preview = max(n, *previews) if n > min(previews) else None
        return Variant(agent, options=tuple(sorted(options.items())), preview=preview)

    def nominal_dt(self) -> float:
        dts = {tracking_env(e).dt for e in self.envs}
        if len(dts) != 1:
            raise ValueError(f"a dt sweep needs envs with one nominal period, got {sorted(dts)}")
        return dts.pop()

    def config(self, catalog: AgentCatalog) -> EvalConfig:
        """The evaluation matrix; raises ValueError if ``metric`` is not a numeric metrics.csv column."""
        config = EvalConfig(
            envs=self.envs,
            references=self.references,
            seeds=self.seeds,
            variants=self.variants(catalog),
            duration=self.duration,
            latency=self.latency,
            measured_latency=self.measured_latency,
        )
        numeric = [c for c in config_columns(config) if c not in ID_COLUMNS + ("diverged",)]
        if self.metric not in numeric:
            raise ValueError(f"unknown metric {self.metric!r}; valid: metrics.csv columns {numeric}")
        return config

    def nominal(self, variable: str) -> float:
        """The value of ``variable`` at the nominal point (NaN for the horizon: each agent's own default,
        ``nominal_horizon``)."""
        if variable == "horizon":
            return math.nan
        if variable == "dt":
            return self.nominal_dt()
        if variable == "latency":
            return self.latency
        return NOMINAL_VALUES[variable]

    def nominal_horizon(self, agent: str, catalog: AgentCatalog, env_id: str) -> float | None:
        """Agent ``agent``'s default prediction horizon [s] on env ``env_id`` (None: it has none)."""
        seconds = catalog.default_horizon_s(agent, tracking_env(env_id).task.plant)
        return None if seconds is None else round(seconds, 9)

    # -- the file --------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Study:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)} - {"sweeps"} | {"sweep"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown study key(s) {unknown}; valid: {sorted(known)}")
        sweeps = []
        for s in d.pop("sweep", []):
            bad = sorted(set(s) - {"variable", "values", "field"})
            if bad or "variable" not in s or "values" not in s:
                raise ValueError(f"each [[sweep]] needs variable and values (and field for mismatch/plant), got {s}")
            sweeps.append(Sweep(s["variable"], s["values"], s.get("field")))
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(sweeps=tuple(sweeps), **fields)

    @classmethod
    def from_toml(cls, path: Path) -> Study:
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"cannot read the study file {path}: {exc}") from None
        return cls.from_dict(data)

    def to_toml(self) -> str:
        def val(v: Any) -> str:
            if isinstance(v, (list, tuple)):
                return "[" + ", ".join(val(x) for x in v) + "]"
            return json.dumps(v)  # strings, ints and floats are valid TOML in JSON form

        keys = ("envs", "agents", "references", "seeds", "metric", "latency")
        lines = [f"{k} = {val(getattr(self, k))}" for k in keys]
        if self.measured_latency:
            lines.append("measured_latency = true")
        if self.duration is not None:
            lines.append(f"duration = {val(self.duration)}")
        for sw in self.sweeps:
            lines += ["", "[[sweep]]", f"variable = {val(sw.variable)}", f"values = {val(list(sw.values))}"]
            if sw.field:
                lines.append(f"field = {val(sw.field)}")
        return "\n".join(lines) + "\n"
