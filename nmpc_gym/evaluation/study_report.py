"""A study's report: per swept variable and env, each agent's curve with confidence intervals and tails,
the break-even points between agents, the deadline points, a markdown section and the figures."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.evaluation.report import number
from nmpc_gym.evaluation.spec import Variant
from nmpc_gym.evaluation.study import (
    FACTOR_VARIABLES,
    UNITS,
    AgentCatalog,
    Study,
    Sweep,
)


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


def coordinate(spec: Variant, sw: Sweep, nominal_value: float | None, dt: float | None = None) -> float | None:
    """The spec's value of ``sw`` if the spec lies on that sweep's axis (the nominal point, at
    ``nominal_value``, lies on every axis), else None. ``dt`` (the nominal period) converts a horizon spec's
    ``horizon`` option from control periods to seconds."""
    nominal = Variant(spec.agent)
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
    if (
        sw.variable == "latency"
        and spec.latency is not None
        and not spec.measured_latency
        and dataclasses.replace(spec, latency=None, measured_latency=None) == nominal
    ):
        return spec.latency
    return None


def curves(
    rows: Sequence[Mapping[str, str]], study: Study, sw: Sweep, env_id: str, catalog: AgentCatalog
) -> list[Curve]:
    """Mean and 95 % bootstrap CI of the study's metric over references x seeds at each point, per agent.

    Agents without a model are flat on the mismatch axis (their nominal value); agents without a prediction
    horizon are left out of the horizon axis and trained policies out of the dt axis (they are not run
    there)."""
    from nmpc_gym.evaluation.metrics import bootstrap_ci, share_above

    nominal_value: float | None = study.nominal(sw.variable)
    horizon = sw.variable == "horizon"
    dt0 = study.nominal_dt() if horizon else None
    names = [
        a
        for a in study.agents
        if not (sw.variable == "dt" and catalog.is_learned(a))
        and not (horizon and catalog.default_horizon_s(a) is None)
    ]
    points: dict[str, dict[float, list[Mapping[str, str]]]] = {a: {} for a in names}
    for r in rows:
        if r["env"] != env_id or r["failed"] or r["reference"] not in study.references:
            continue
        spec = Variant.from_json(r["spec"])
        if horizon and spec.agent in points:
            nominal_value = study.nominal_horizon(spec.agent, catalog, env_id)  # each agent's own default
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


def crossings(a: Curve, b: Curve, log_x: bool, statistic: str = "mean") -> list[tuple[float, str]]:
    """Where curve ``a`` crosses ``b`` (linear interpolation between sweep points, in log x for factors), on
    the curves' ``statistic`` ("mean" or "median"): [(x, "a overtakes b" or "b overtakes a")]. A flat curve is
    its nominal value everywhere."""
    xs = sorted(set(a.x) | set(b.x)) if not (a.flat or b.flat) else (b.x if a.flat else a.x)
    if len(xs) < 2:
        return []

    def at(c: Curve, x: float) -> float:
        y = getattr(c, statistic)
        return y[0] if c.flat else (y[c.x.index(x)] if x in c.x else math.nan)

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
    run: Path, study: Study, rows: Sequence[Mapping[str, str]], catalog: AgentCatalog, figures: bool = True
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
            section, data[env_id][sw.name] = _sweep_section(cs, sw, label)
            lines += section
            if figures:
                _sweep_figure(run / "sweeps" / f"{env_name}_{sw.name}.png", cs, sw, label, study.metric, env_name)
    return "\n".join(lines), data


def _sweep_section(cs: list[Curve], sw: Sweep, label: str) -> tuple[list[str], dict[str, Any]]:
    """The lines of one env's sweep of one variable (its tables, break-even points and, for dt, deadlines) and
    its entry of ``sweeps.json``."""
    xs = sorted({x for c in cs for x in c.x})

    def mean_cell(c: Curve, i: int) -> str:
        return f"{_fmt(c.mean[i])} [{_fmt(c.lo[i])}, {_fmt(c.hi[i])}]" + (
            f" ({c.diverged[i]} div.)" if c.diverged[i] else ""
        )

    def tails_cell(c: Curve, i: int) -> str:
        return (
            f"{_fmt(c.median[i])} [{_fmt(c.median_lo[i])}, {_fmt(c.median_hi[i])}] / "
            f"{_fmt(c.iqm[i])} [{_fmt(c.iqm_lo[i])}, {_fmt(c.iqm_hi[i])}] / {_fmt(c.max[i])} / "
            f"{_pct(c.share_above_3x_median[i])}"
        )

    lines = [f"### {label}: {UNITS[sw.variable]}", "", *_point_table(cs, xs, mean_cell), ""]
    lines += [
        "Tails at each point: median [95 % CI] / IQM [95 % CI] / max / share of episodes above 3x the point's median:",
        "",
        *_point_table(cs, xs, tails_cell),
    ]
    if sw.variable == "horizon":
        lines += ["", "act() p50 [ms] (median over episodes) at each horizon:", ""]
        lines += _point_table(cs, xs, lambda c, i: f"{c.ct_p50_ms[i]:.4f}")
    cross, cross_median = (
        [
            (x, text)
            for i, a in enumerate(cs)
            for b in cs[i + 1 :]
            for x, text in crossings(a, b, sw.variable in FACTOR_VARIABLES, statistic)
        ]
        for statistic in ("mean", "median")
    )
    lines += ["", *_crossing_lines(cross, cross_median, label)]
    entry: dict[str, Any] = {
        "curves": [dataclasses.asdict(c) for c in cs],
        "crossings": [{"x": x, "event": t} for x, t in cross],
        "crossings_median": [{"x": x, "event": t} for x, t in cross_median],
    }
    if sw.variable == "dt":
        deadline_lines, entry["deadlines"] = _deadlines(cs)
        lines += ["", *deadline_lines]
    lines.append("")
    return lines, entry


def _point_table(cs: list[Curve], xs: list[float], cell: Callable[[Curve, int], str]) -> list[str]:
    """A markdown table of one row per curve and one column per sweep point: ``cell(curve, index of the point)``,
    or a dash where the curve has no such point."""
    lines = ["| agent | " + " | ".join(_fmt(x) for x in xs) + " |", "|---" * (len(xs) + 1) + "|"]
    for c in cs:
        cells = [cell(c, c.x.index(x)) if x in c.x else "—" for x in xs]
        lines.append(f"| {c.agent} | " + " | ".join(cells) + " |")
    return lines


def _crossing_lines(cross: list[tuple[float, str]], cross_median: list[tuple[float, str]], label: str) -> list[str]:
    """The break-even points of the mean curves, each checked on the median curves, then those of the median
    curves alone (or a line saying none cross)."""
    if not (cross or cross_median):
        return ["No curves cross within the swept range (mean or median)."]
    lines = [
        "Break-even points (linear interpolation between sweep points) of the mean curves, each checked "
        "on the median curves:",
        "",
    ]
    for x, text in sorted(cross):
        on_median = [xm for xm, tm in cross_median if tm == text]
        check = f"median ≈ {_fmt(on_median[0])}" if on_median else "**not on the median**"
        lines.append(f"- {text} at {label} ≈ {_fmt(x)} ({check})")
    seen = {t for _, t in cross}
    return lines + [
        f"- {t} at {label} ≈ {_fmt(x)} on the median only" for x, t in sorted(cross_median) if t not in seen
    ]


def _deadlines(cs: list[Curve]) -> tuple[list[str], dict[str, dict]]:
    """The dt sweep's compute deadlines: a table of each agent's p95 act() time per dt, the smallest dt it fits
    in and the largest it misses at, and the same as ``{agent: {"fits_down_to", "misses_at"}}``."""
    lines = ["| agent | p95 act() [ms] per dt | fits down to dt | misses at dt |", "|---|---|---|---|"]
    deadlines = {}
    for c in cs:
        fit, miss = deadline_points(c)
        deadlines[c.agent] = {"fits_down_to": fit, "misses_at": miss}
        per = ", ".join(f"{_fmt(x * 1e3)} ms: {ct:.3f}" for x, ct in zip(c.x, c.ct_p95_ms, strict=True))
        lines.append(f"| {c.agent} | {per} | {_fmt(fit) if fit else 'none'} | {_fmt(miss) if miss else 'none'} |")
    return lines, deadlines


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
