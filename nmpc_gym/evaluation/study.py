"""Studies: the evaluation matrix crossed with swept variables, described by one TOML file.

A study sweeps each variable on its own around the nominal conditions (one-at-a-time), every point
with the full set of envs x references x seeds. Variables:

- ``mismatch``: a factor on one field of the agents' prediction models (``field``; default the plant's
  ``mismatch_field``); applies to model-based agents, the true plant stays nominal (agents without a
  model are run at the nominal point only and drawn as flat lines);
- ``plant``: the same factor on the *true* plant, prediction models nominal (RL policies have no model to
  mismatch, so this is the axis on which they compare);
- ``dt``: the control period [s], with horizons constant in seconds (``agents.horizon_options``), the
  env's preview constant in seconds; RL policies are trained for one period and are left out;
- ``horizon``: the prediction horizon [s], mapped to each agent's own option in control periods of the
  envs' nominal period (``agents.horizon_at``: nMPC's and PIDnMPC's N, SnMPC's Nu, the full NMPCs' N); every
  value must be a whole number of periods. Each agent's nominal point is its own default horizon; where a
  horizon is longer than the env's reference preview the preview is lengthened to cover it (every agent
  sees the reference over its whole horizon). Agents without a horizon (PID, RL) run at the nominal point
  only and are drawn flat;
- ``noise`` (measurement noise std), ``disturbance`` (constant input disturbance), ``latency`` [s]
  (``fixed:T``).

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nmpc_gym.evaluation.report import number
from nmpc_gym.evaluation.runner import ID_COLUMNS, AgentSpec, EvalConfig, parse_latency, spec_from_json, tracking_env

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
NOMINAL = {"mismatch": 1.0, "plant": 1.0, "noise": 0.0, "disturbance": 0.0}  # dt: the env's; latency: the study's;
# horizon: each agent's own default (``AgentCatalog.default_horizon``)
POSITIVE_VARIABLES = (*FACTOR_VARIABLES, "dt", "horizon")


class AgentCatalog(Protocol):
    """What a study asks about agents (the ``agents`` package is one): the harness knows no agent names."""

    def is_model_based(self, name: str) -> bool: ...

    def is_learned(self, name: str) -> bool: ...

    def horizon_options(self, name: str, factor: float) -> dict[str, Any]: ...

    def default_horizon(self, name: str) -> int | None: ...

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
    out = []
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ValueError(f"sweep values must be finite numbers, got {v!r} in {values!r}")
        out.append(float(v))
    return tuple(out)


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
    """The evaluation matrix and the swept variables (``to_toml``/``from_toml`` round-trip)."""

    envs: tuple[str, ...]
    agents: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    sweeps: tuple[Sweep, ...]
    duration: float | None = None
    metric: str = "nrmse_worst"
    latency: str = "0"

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
        if not isinstance(self.metric, str) or not isinstance(self.latency, str):
            raise ValueError(f"metric and latency must be strings, got {self.metric!r} and {self.latency!r}")
        if self.duration is not None and (not isinstance(self.duration, (int, float)) or self.duration <= 0):
            raise ValueError(f"duration must be a number of seconds > 0, got {self.duration!r}")
        names = [s.name for s in self.sweeps]
        if len(set(names)) != len(names):
            raise ValueError(f"each variable is swept once per study, got {names}")

    # -- the matrix ------------------------------------------------------------------------------
    def specs(self, catalog: AgentCatalog) -> tuple[AgentSpec, ...]:
        """Every agent at the nominal point, then each sweep's other points (see the module docstring)."""
        out = [AgentSpec(a) for a in self.agents]
        for sw in self.sweeps:
            if sw.variable == "horizon" and not any(catalog.default_horizon(a) is not None for a in self.agents):
                raise ValueError(
                    f"a horizon sweep needs an agent with a prediction horizon; none of {list(self.agents)} has one"
                )
            for agent in self.agents:
                for v in sw.values:
                    spec = self._spec(sw, agent, v, catalog)
                    if spec is not None and spec not in out:
                        out.append(spec)
        return tuple(out)

    def _spec(self, sw: Sweep, agent: str, v: float, catalog: AgentCatalog) -> AgentSpec | None:
        if sw.variable == "dt":
            dt0 = self.nominal_dt()
            if catalog.is_learned(agent) or math.isclose(v, dt0):
                return None
            return AgentSpec(agent, options=tuple(sorted(catalog.horizon_options(agent, dt0 / v).items())), dt=v)
        if sw.variable == "horizon":
            return self._horizon_spec(agent, v, catalog)
        if v == self.nominal(sw.variable):
            return None
        if sw.variable == "mismatch":
            return AgentSpec(agent, mismatch=v, mismatch_field=sw.field) if catalog.is_model_based(agent) else None
        if sw.variable == "plant":
            return AgentSpec(agent, plant_factors=((sw.field, v),))
        if sw.variable == "noise":
            return AgentSpec(agent, measurement_noise=v)
        if sw.variable == "disturbance":
            return AgentSpec(agent, input_disturbance=v)
        return AgentSpec(agent, latency=f"fixed:{v:g}")

    def _horizon_spec(self, agent: str, seconds: float, catalog: AgentCatalog) -> AgentSpec | None:
        """Agent at a horizon of ``seconds`` (None at its default, or if it has no horizon); the preview is
        lengthened to the horizon where the envs' is shorter."""
        default = catalog.default_horizon(agent)
        if default is None:
            return None
        dt0 = self.nominal_dt()
        try:
            options = catalog.horizon_at(agent, seconds, dt0)
        except ValueError as exc:
            raise ValueError(f"horizon sweep, value {seconds!r} for agent {agent!r}: {exc}") from None
        if options == catalog.horizon_at(agent, default * dt0, dt0):
            return None
        n = max(int(v) for v in options.values())
        previews = [tracking_env(e).task.preview for e in self.envs]
        preview = max(n, *previews) if n > min(previews) else None
        return AgentSpec(agent, options=tuple(sorted(options.items())), preview=preview)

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
            agents=self.specs(catalog),
            duration=self.duration,
            latency=self.latency,
        )
        numeric = [c for c in config.columns() if c not in ID_COLUMNS + ("diverged",)]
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
            return parse_latency(self.latency)[1]
        return NOMINAL[variable]

    def nominal_horizon(self, agent: str, catalog: AgentCatalog) -> float | None:
        """Agent ``agent``'s default prediction horizon [s] at the envs' nominal period (None: it has none)."""
        n = catalog.default_horizon(agent)
        return None if n is None else round(n * self.nominal_dt(), 9)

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
        return cls(sweeps=tuple(sweeps), **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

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

        lines = [
            f"{k} = {val(getattr(self, k))}" for k in ("envs", "agents", "references", "seeds", "metric", "latency")
        ]
        if self.duration is not None:
            lines.append(f"duration = {val(self.duration)}")
        for sw in self.sweeps:
            lines += ["", "[[sweep]]", f"variable = {val(sw.variable)}", f"values = {val(list(sw.values))}"]
            if sw.field:
                lines.append(f"field = {val(sw.field)}")
        return "\n".join(lines) + "\n"


# -- analysis ------------------------------------------------------------------------------------------
@dataclass
class Curve:
    """One agent's metric along one swept variable on one env: x, mean and its CI, the tails (median and IQM
    with their CIs, the maximum, the share of episodes above 3x the point's median), and the median p50 and
    p95 compute times."""

    agent: str
    x: list[float] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    lo: list[float] = field(default_factory=list)
    hi: list[float] = field(default_factory=list)
    ct_p95_ms: list[float] = field(default_factory=list)
    n: list[int] = field(default_factory=list)
    median: list[float] = field(default_factory=list)
    median_lo: list[float] = field(default_factory=list)
    median_hi: list[float] = field(default_factory=list)
    iqm: list[float] = field(default_factory=list)
    iqm_lo: list[float] = field(default_factory=list)
    iqm_hi: list[float] = field(default_factory=list)
    max: list[float] = field(default_factory=list)
    share_above_3x_median: list[float] = field(default_factory=list)
    ct_p50_ms: list[float] = field(default_factory=list)
    diverged: list[int] = field(default_factory=list)
    flat: bool = False  # the agent does not depend on this variable (run at the nominal point only)


def coordinate(spec: AgentSpec, sw: Sweep, nominal_value: float, dt: float | None = None) -> float | None:
    """The spec's value of ``sw`` if the spec lies on that sweep's axis (the nominal point, at
    ``nominal_value``, lies on every axis), else None. ``dt`` (the nominal period) converts a horizon spec's
    ``horizon`` option from control periods to seconds."""
    nominal = AgentSpec(spec.agent)
    if spec == nominal:
        return nominal_value
    if sw.variable == "horizon":
        opts = dict(spec.options)
        if dt is None or set(opts) != {"horizon"} or dataclasses.replace(spec, options=(), preview=None) != nominal:
            return None
        return round(opts["horizon"] * dt, 9)
    if (
        sw.variable == "mismatch"
        and spec.mismatch_field == sw.field
        and spec.mismatch != 1.0
        and dataclasses.replace(spec, mismatch=1.0, mismatch_field=None) == nominal
    ):
        return spec.mismatch
    if (
        sw.variable == "plant"
        and len(spec.plant_factors) == 1
        and spec.plant_factors[0][0] == sw.field
        and dataclasses.replace(spec, plant_factors=()) == nominal
    ):
        return float(spec.plant_factors[0][1])
    if sw.variable == "dt" and spec.dt is not None and dataclasses.replace(spec, dt=None, options=()) == nominal:
        return spec.dt
    if (
        sw.variable == "noise"
        and spec.measurement_noise
        and dataclasses.replace(spec, measurement_noise=0.0) == nominal
    ):
        return spec.measurement_noise
    if (
        sw.variable == "disturbance"
        and spec.input_disturbance
        and dataclasses.replace(spec, input_disturbance=0.0) == nominal
    ):
        return spec.input_disturbance
    if sw.variable == "latency" and spec.latency and dataclasses.replace(spec, latency=None) == nominal:
        return float(spec.latency.split(":", 1)[1])
    return None


def curves(rows: Sequence[dict[str, str]], study: Study, sw: Sweep, env_id: str, catalog: AgentCatalog) -> list[Curve]:
    """Mean and 95 % bootstrap CI of the study's metric over references x seeds at each point, per agent.

    Agents without a model are flat on the mismatch axis (their nominal value); agents without a prediction
    horizon are left out of the horizon axis and trained policies out of the dt axis (they are not run
    there)."""
    from nmpc_gym.evaluation.metrics import bootstrap_ci, share_above

    nominal_value = study.nominal(sw.variable)
    horizon = sw.variable == "horizon"
    dt0 = study.nominal_dt() if horizon else None
    names = [
        a
        for a in study.agents
        if not (sw.variable == "dt" and catalog.is_learned(a)) and not (horizon and catalog.default_horizon(a) is None)
    ]
    points: dict[str, dict[float, list[dict[str, str]]]] = {a: {} for a in names}
    for r in rows:
        if r["env"] != env_id or r["failed"] == "True" or r["reference"] not in study.references:
            continue
        spec = spec_from_json(r["spec"])
        if horizon and spec.agent in points:
            nominal_value = study.nominal_horizon(spec.agent, catalog)  # each agent's own default
        x = coordinate(spec, sw, nominal_value, dt0)
        if x is not None and spec.agent in points:
            points[spec.agent].setdefault(x, []).append(r)
    out = []
    for agent, by_x in points.items():
        if not by_x:
            continue
        c = Curve(agent, flat=sw.variable == "mismatch" and not catalog.is_model_based(agent))
        for x in sorted(by_x):
            vals = np.array([number(r[study.metric]) for r in by_x[x]])
            mean, lo, hi = bootstrap_ci(vals)  # a diverged episode keeps its (large) metric; counted below
            c.x.append(x)
            c.mean.append(mean)
            c.lo.append(lo)
            c.hi.append(hi)
            c.ct_p95_ms.append(float(np.median([number(r["ct_p95_ms"]) for r in by_x[x]])))
            c.ct_p50_ms.append(float(np.median([number(r["ct_p50_ms"]) for r in by_x[x]])))
            for name in ("median", "iqm"):
                est, elo, ehi = bootstrap_ci(vals, statistic=name)
                getattr(c, name).append(est)
                getattr(c, f"{name}_lo").append(elo)
                getattr(c, f"{name}_hi").append(ehi)
            finite = vals[np.isfinite(vals)]
            c.max.append(float(finite.max()) if finite.size else math.nan)
            c.share_above_3x_median.append(share_above(vals, 3.0))
            c.n.append(int(np.isfinite(vals).sum()))
            c.diverged.append(sum(r.get("diverged") == "True" for r in by_x[x]))
        out.append(c)
    return out


def crossings(a: Curve, b: Curve, log_x: bool) -> list[tuple[float, str]]:
    """Where curve ``a`` crosses ``b`` (linear interpolation between sweep points, in log x for factors):
    [(x, "a overtakes b" or "b overtakes a")]. A flat curve is its nominal value everywhere."""
    xs = sorted(set(a.x) | set(b.x)) if not (a.flat or b.flat) else (b.x if a.flat else a.x)
    if len(xs) < 2:
        return []

    def at(c: Curve, x: float) -> float:
        return c.mean[0] if c.flat else (c.mean[c.x.index(x)] if x in c.x else math.nan)

    d = [at(a, x) - at(b, x) for x in xs]
    out = []
    for i in range(len(xs) - 1):
        d0, d1 = d[i], d[i + 1]
        if not (math.isfinite(d0) and math.isfinite(d1)) or d0 == 0 or np.sign(d0) == np.sign(d1):
            continue
        x0, x1 = (math.log(xs[i]), math.log(xs[i + 1])) if log_x else (xs[i], xs[i + 1])
        xc = x0 + (x1 - x0) * d0 / (d0 - d1)
        xc = math.exp(xc) if log_x else xc
        better = a.agent if d1 < 0 else b.agent  # lower is better after the crossing
        worse = b.agent if better == a.agent else a.agent
        out.append((xc, f"{better} overtakes {worse}"))
    return out


def deadline_points(c: Curve) -> tuple[float | None, float | None]:
    """dt sweep: (smallest dt whose median p95 act() time fits in dt, largest dt where it does not)."""
    fits = [x for x, ct in zip(c.x, c.ct_p95_ms, strict=True) if ct * 1e-3 <= x]
    misses = [x for x, ct in zip(c.x, c.ct_p95_ms, strict=True) if ct * 1e-3 > x]
    return (min(fits) if fits else None), (max(misses) if misses else None)


def _pct(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{100 * v:.0f} %"


def _fmt(v: float) -> str:
    return "n/a" if not math.isfinite(v) else (f"{v:.3g}" if abs(v) < 1e4 else f"{v:.2e}")


def sweep_report(
    run: Path, study: Study, rows: Sequence[dict[str, str]], catalog: AgentCatalog, figures: bool = True
) -> tuple[str, dict]:
    """``sweeps.md`` text and the numbers behind it ({env: {sweep: [curve dicts], crossings, deadlines}}).

    Per env and swept variable: a table of mean [95 % CI] of the metric per agent and point, the
    break-even points (where one agent's curve crosses another's), and for dt the compute deadline
    (the smallest period each agent's p95 act() time fits in). With ``figures`` writes
    ``sweeps/<env>_<variable>.png`` (metric vs variable, one line and CI band per agent).
    """
    run = Path(run)
    lines = [
        f"# Sweeps: {study.metric}",
        "",
        f"Mean over {len(study.references)} reference(s) ({', '.join(study.references)}) x {len(study.seeds)} "
        "seed(s) [95 % bootstrap CI]; one variable at a time, the others nominal. Flat agents (no model) "
        "were run at the nominal point only. Lower is better.",
        "",
    ]
    data: dict[str, Any] = {}
    for env_id in study.envs:
        env_name = env_id.split("/")[-1]
        lines += [f"## {env_name}", ""]
        data[env_id] = {}
        for sw in study.sweeps:
            cs = curves(rows, study, sw, env_id, catalog)
            label = f"{sw.variable}" + (f" ({sw.field})" if sw.field else "")
            xs = sorted({x for c in cs for x in c.x})
            lines += [
                f"### {label}: {UNITS[sw.variable]}",
                "",
                "| agent | " + " | ".join(_fmt(x) for x in xs) + " |",
                "|---" * (len(xs) + 1) + "|",
            ]
            for c in cs:
                cells = []
                for x in xs:
                    if x in c.x:
                        i = c.x.index(x)
                        cell = f"{_fmt(c.mean[i])} [{_fmt(c.lo[i])}, {_fmt(c.hi[i])}]"
                        cell += f" ({c.diverged[i]} div.)" if c.diverged[i] else ""
                    else:
                        cell = "—"
                    cells.append(cell)
                lines.append(f"| {c.agent} | " + " | ".join(cells) + " |")
            lines += [
                "",
                "Tails at each point: median [95 % CI] / IQM [95 % CI] / max / share of episodes above "
                "3x the point's median:",
                "",
                "| agent | " + " | ".join(_fmt(x) for x in xs) + " |",
                "|---" * (len(xs) + 1) + "|",
            ]
            for c in cs:
                cells = []
                for x in xs:
                    if x not in c.x:
                        cells.append("—")
                        continue
                    i = c.x.index(x)
                    cells.append(
                        f"{_fmt(c.median[i])} [{_fmt(c.median_lo[i])}, {_fmt(c.median_hi[i])}] / "
                        f"{_fmt(c.iqm[i])} [{_fmt(c.iqm_lo[i])}, {_fmt(c.iqm_hi[i])}] / {_fmt(c.max[i])} / "
                        f"{_pct(c.share_above_3x_median[i])}"
                    )
                lines.append(f"| {c.agent} | " + " | ".join(cells) + " |")
            if sw.variable == "horizon":
                lines += [
                    "",
                    "act() p50 [ms] (median over episodes) at each horizon:",
                    "",
                    "| agent | " + " | ".join(_fmt(x) for x in xs) + " |",
                    "|---" * (len(xs) + 1) + "|",
                ]
                for c in cs:
                    cells = [f"{c.ct_p50_ms[c.x.index(x)]:.4f}" if x in c.x else "—" for x in xs]
                    lines.append(f"| {c.agent} | " + " | ".join(cells) + " |")
            cross = [
                (x, text)
                for i, a in enumerate(cs)
                for b in cs[i + 1 :]
                for x, text in crossings(a, b, sw.variable in FACTOR_VARIABLES)
            ]
            lines += [""]
            if cross:
                lines += ["Break-even points (linear interpolation between sweep points):", ""]
                lines += [f"- {text} at {label} ≈ {_fmt(x)}" for x, text in sorted(cross)]
            else:
                lines += ["No curves cross within the swept range."]
            entry: dict[str, Any] = {
                "curves": [dataclasses.asdict(c) for c in cs],
                "crossings": [{"x": x, "event": t} for x, t in cross],
            }
            if sw.variable == "dt":
                lines += ["", "| agent | p95 act() [ms] per dt | fits down to dt | misses at dt |", "|---|---|---|---|"]
                entry["deadlines"] = {}
                for c in cs:
                    fit, miss = deadline_points(c)
                    entry["deadlines"][c.agent] = {"fits_down_to": fit, "misses_at": miss}
                    per = ", ".join(f"{_fmt(x * 1e3)} ms: {ct:.3f}" for x, ct in zip(c.x, c.ct_p95_ms, strict=True))
                    lines.append(
                        f"| {c.agent} | {per} | {_fmt(fit) if fit else 'none'} | {_fmt(miss) if miss else 'none'} |"
                    )
            lines.append("")
            data[env_id][sw.name] = entry
            if figures:
                _sweep_figure(run / "sweeps" / f"{env_name}_{sw.name}.png", cs, sw, label, study.metric, env_name)
    return "\n".join(lines), data


def _sweep_figure(path: Path, cs: list[Curve], sw: Sweep, label: str, metric: str, env_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    xs = sorted({x for c in cs for x in c.x})
    for c in cs:
        finite = [i for i, m in enumerate(c.mean) if math.isfinite(m)]
        if not finite:
            continue
        if c.flat:
            ax.axhline(c.mean[0], ls="--", lw=1.2, label=f"{c.agent} (no model: nominal)", color=None)
            continue
        x = [c.x[i] for i in finite]
        (line,) = ax.plot(x, [c.mean[i] for i in finite], marker="o", ms=4, label=c.agent)
        ax.fill_between(x, [c.lo[i] for i in finite], [c.hi[i] for i in finite], color=line.get_color(), alpha=0.15)
    if sw.variable in (*FACTOR_VARIABLES, "dt", "horizon"):
        ax.set_xscale("log")
    if len(xs) > 1:
        ax.set_xlim(min(xs), max(xs))
    ax.set_yscale("log")
    ax.set_xlabel(f"{label}: {UNITS[sw.variable]}")
    ax.set_ylabel(f"{metric} (mean, 95 % CI)")
    ax.set_title(f"{env_name}: {metric} vs {label}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
