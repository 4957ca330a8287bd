"""Regenerate docs/sim_to_real.md: the agents of ``AGENTS`` on the ideal env and on the rig (``make sim-to-real``).

    python scripts/sim_to_real.py [--workers 2] [--executor local|ray] [--runs runs/sim_to_real] [--docs docs]

The agents keep the ideal model they have today; the rig (``nmpc_gym.realism``) is drawn per episode by the
seed, after the reference, so seed s runs the same reference and initial state on the ideal env and on rig s.

1. ``ideal`` / ``rig``: every agent of ``AGENTS`` on the seeded families, 10 seeds (10 rigs per family), on the
   ideal ids and on the rig ids;
2. ``effects``: each effect group alone at its rig range (``EFFECTS``: a family of rigs with only those fields
   drawn), the flexible joint at the plant's flexible rig, then all together (the rig family);
3. ``sweeps``: each effect's size (``SWEEPS``) against each agent's error, one seeded family;
4. ``fixes``: what the agents' own options change on the rig (``FIXES``): the state estimator and delay
   compensation of the model-based agents, the disturbance estimate off, move suppression raised.

Every part is a run directory of ``nmpc_gym.evaluation.runner.evaluate``; rerunning resumes them.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import agents
from experiments.pages import (
    PageRun,
    PartRuns,
    code_note,
    commit_label,
    made_at,
    parse_page_run,
    shown_path,
    versions_text,
)
from nmpc_gym import realism as rigs
from nmpc_gym.evaluation.provenance import git_commit
from nmpc_gym.evaluation.report import number, quality_column
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.plants.arm import ARM
from nmpc_gym.plants.pendulum import PENDULUM
from nmpc_gym.references import FAMILIES

PLANTS = {  # plant: (ideal id, rig id, plant record)
    "pendulum": ("nmpc_gym/InvertedPendulum-v0", "nmpc_gym/InvertedPendulumRig-v0", PENDULUM),
    "arm": ("nmpc_gym/TwoLinkArm-v0", "nmpc_gym/TwoLinkArmRig-v0", ARM),
}
AGENTS = ("pid", "pidnmpc", "snmpc", "nmpc", "gnmpc", "rti", "ppo", "ppo_residual", "ppo_dr")
# the effect and sweep parts leave out ppo_residual (a bounded correction of PID that the rig moves as little as
# PID, section 2): 11 % fewer episodes
FEW = tuple(a for a in AGENTS if a != "ppo_residual")
SEEDS = tuple(range(10))  # 10 rigs per family
EFFECT_SEEDS = tuple(range(5))
EFFECT_REFERENCES = ("step", "sine")
SWEEP_SEEDS = (0, 1, 2)
SWEEP_REFERENCE = "sine"
ROOT = Path(__file__).resolve().parents[1]
RL_RIG = "ppo | trained on the rig"
BREAKS = 2.0  # an effect "breaks" an agent that it makes more than 2x worse (the survival bound) ...
FLOOR = 0.01  # ... and worse than 1 % nRMSE (0.01 rad RMSE on steps): 60x of gnmpc's ideal 3e-6 is still tracking
TV_BOUND = 3.0  # and the input's total variation may grow at most 3x
# effect groups: (fields drawn from the plant's rig ranges, fields set in the base rig)
EFFECTS: dict[str, tuple[tuple[str, ...], dict[str, Any]]] = {
    "actuator": (("torque_gain", "actuator_lag", "dead_zone", "no_load_speed"), {"input_resolution": 1 / 2048}),
    "friction": (("coulomb", "static_ratio", "stribeck_velocity", "viscous"), {}),
    "armature": (("armature",), {}),
    "encoder": (("encoder_counts",), {}),
    "velocity estimate": (("velocity_cutoff",), {"velocity": "difference"}),
    "encoder + velocity": (("encoder_counts", "velocity_cutoff"), {"velocity": "difference"}),
    "latency": (("latency",), {}),
    "sensor delay": ((), {"sensor_delay": 1}),
    "timing": (("jitter", "overrun_probability"), {}),
}
# severity sweeps: (field, levels, other fields of the rig)
SWEEPS: dict[str, tuple[str, tuple[Any, ...], dict[str, Any]]] = {
    "latency [ms]": ("latency", (0.002, 0.005, 0.01, 0.02, 0.04), {}),
    "encoder [counts/rev], raw difference": (
        "encoder_counts", (8192, 4096, 2048, 1024, 512), {"velocity": "difference"}
    ),
    "velocity low-pass [Hz], 4096 counts": (
        "velocity_cutoff", (40.0, 20.0, 10.0, 5.0, 2.5), {"velocity": "difference", "encoder_counts": 4096}
    ),
    "dead zone [of u_max]": ("dead_zone", (0.01, 0.02, 0.05, 0.1, 0.2), {}),
    "actuator lag [ms]": ("actuator_lag", (0.001, 0.002, 0.005, 0.01, 0.02), {}),
    "Coulomb friction [x lab]": ("coulomb", (0.5, 1.0, 2.0, 4.0, 8.0), {"static_ratio": 1.2}),
}  # fmt: skip
MODEL_BASED = ("pidnmpc", "snmpc", "nmpc", "gnmpc", "rti")
KALMAN = (("estimator", "kalman"),)
COMPENSATED = KALMAN + (("delay_compensation", "rig"),)  # "rig": the plant's lab rig's latency
SUPPRESSED = {"nmpc": (("lam_rel", 0.1),), "gnmpc": (("du_weight", 1e-4),), "rti": (("du_weight", 1e-4),)}
# what each fix sets: (label, {agent: options}); move suppression: 10x nMPC's relative lambda, gnmpc's and rti's
# move-rate weight at the input weight itself (100x their default)
FIXES: tuple[tuple[str, dict[str, tuple[tuple[str, Any], ...]]], ...] = (
    ("Kalman filter", {a: KALMAN for a in MODEL_BASED}),
    ("Kalman + delay compensation", {a: COMPENSATED for a in MODEL_BASED}),
    ("move suppression", SUPPRESSED),
    ("Kalman + delay compensation + move suppression", {a: COMPENSATED + o for a, o in SUPPRESSED.items()}),
    ("disturbance estimate off", {"nmpc": (("disturbance_gain", 0.0),), "gnmpc": (("disturbance_gain", 0.0),)}),
)
SNMPC_HORIZONS = (5, 20, 40)  # section 7: SnMPC's single move fitted over fewer or more samples than its default
IDENTIFIED = (  # the arm's rotor inertias known (the lab rig's)
    "identified model",
    "identified model + Kalman + delay compensation",
    "identified model + Kalman + delay compensation + move suppression",
)
RIG_MODELS = ROOT / "agents" / "models"  # ppo_<rig id>.zip: PPO trained on the rig


def effect_family(plant: Any, effect: str) -> dict[str, Any]:
    """The JSON form of a family of rigs with only ``effect``'s fields drawn (the plant's rig ranges)."""
    rig = plant.rig
    if effect == "flexible joint":
        flex = rig.flexible
        fields = ("armature", "stiffness", "joint_damping", "backlash")
        return {k: list(v) if isinstance(v, tuple) else v for k, v in ((f, getattr(flex, f)) for f in fields)}
    drawn, base = EFFECTS[effect]
    ranges = {f: _json(rig.ranges[f]) for f in drawn if f in rig.ranges}
    if not ranges:
        return dict(base)
    return {"base": dict(base), "ranges": ranges, "log": [f for f in rig.log if f in ranges]}


def sweep_rig(plant: Any, sweep: str, level: Any) -> dict[str, Any]:
    field, _, others = SWEEPS[sweep]
    value = level
    if field == "coulomb":  # multiples of the plant's lab rig
        value = [level * c for c in rigs.per_joint("coulomb", plant.rig.lab.coulomb, plant.nu)]
    return {**others, field: value}


def _json(v: Any) -> Any:
    return [_json(x) for x in v] if isinstance(v, (tuple, list)) else v


def effects_of(plant: Any) -> tuple[str, ...]:
    """The effect groups of this plant: those its rig draws or sets (the pendulum's has no armature range), and
    the flexible joint."""
    return tuple(e for e, (drawn, base) in EFFECTS.items() if base or any(f in plant.rig.ranges for f in drawn)) + (
        "flexible joint",
    )


def naive(agent: str, options: tuple = ()) -> tuple:
    """``options`` on top of the agent as it was before the rig-ready defaults: state feedback on the observed state
    without delay compensation (the model-based agents), no derivative filter (PID). This page measures what the rig
    does to a controller that ignores it; docs/rig_ready.md the rig-ready defaults."""
    base: dict[str, Any] = {}
    if agents.is_model_based(agent):
        base = {"estimator": "none", "delay_compensation": 0.0}
    elif agent == "pid":
        base = {"derivative_cutoff": 0.0}
    return tuple({**base, **dict(options)}.items())


def variant(agent: str, label: str, realism: dict[str, Any] | None, options: tuple = ()) -> Variant:
    env_options = (("realism", realism),) if realism is not None else ()
    return Variant(agent, options=naive(agent, options), label=f"{agent} | {label}", env_options=env_options)


def fix_options(options: tuple, plant: Any) -> tuple:
    """A fix's options with "rig" replaced by the plant's lab rig's latency (the latency the fix compensates)."""
    return tuple((k, plant.rig.lab.latency if v == "rig" else v) for k, v in options)


def parts(smoke: bool) -> dict[str, EvalConfig]:
    seeds, effect_seeds, sweep_seeds = ((0,), (0,), (0,)) if smoke else (SEEDS, EFFECT_SEEDS, SWEEP_SEEDS)
    duration = 1.0 if smoke else None
    out: dict[str, EvalConfig] = {}
    for name, (ideal, rig_id, plant) in PLANTS.items():
        plain = tuple(Variant(a, options=naive(a), label=a) for a in AGENTS)  # rows keyed by the agent
        out[f"ideal_{name}"] = EvalConfig((ideal,), FAMILIES, seeds, plain, duration)
        out[f"rig_{name}"] = EvalConfig((rig_id,), FAMILIES, seeds, plain, duration)
        effects = tuple(variant(a, e, effect_family(plant, e)) for e in effects_of(plant) for a in FEW)
        out[f"effects_{name}"] = EvalConfig((ideal,), EFFECT_REFERENCES, effect_seeds, effects, duration)
        sweeps = tuple(
            variant(a, f"{s} = {level:g}", sweep_rig(plant, s, level))
            for s, (_, levels, _) in SWEEPS.items()
            for level in levels
            for a in FEW
        )
        out[f"sweeps_{name}"] = EvalConfig((ideal,), (SWEEP_REFERENCE,), sweep_seeds, sweeps, duration)
        fixes = tuple(
            Variant(a, options=naive(a, fix_options(opts, plant)), label=f"{a} | {label}")
            for label, by_agent in FIXES
            for a, opts in by_agent.items()
            if all(k in agents.options_of(a) for k, _ in opts)
        )
        if fixes:
            out[f"fixes_{name}"] = EvalConfig((rig_id,), FAMILIES, seeds, fixes, duration)
        if "J1" in plant.params_type.field_names():  # the rotor inertias the model can hold: the lab rig's
            known = tuple((f"J{j + 1}", v) for j, v in enumerate(rigs.per_joint("armature", plant.rig.lab.armature, 2)))
            opts = {
                IDENTIFIED[0]: {a: () for a in MODEL_BASED},
                IDENTIFIED[1]: {a: COMPENSATED for a in MODEL_BASED},
                IDENTIFIED[2]: {a: COMPENSATED + o for a, o in SUPPRESSED.items()},
            }
            identified = tuple(
                Variant(a, options=naive(a, fix_options(o, plant)), model_values=known, label=f"{a} | {label}")
                for label, by_agent in opts.items()
                for a, o in by_agent.items()
            )
            out[f"identified_{name}"] = EvalConfig((rig_id,), FAMILIES, seeds, identified, duration)
        horizons = tuple(
            Variant("snmpc", options=naive("snmpc", (("horizon", n),)), label=f"snmpc | horizon {n}")
            for n in SNMPC_HORIZONS
        )
        out[f"snmpc_{name}"] = EvalConfig((ideal, rig_id), FAMILIES, seeds, horizons, duration)
        model = RIG_MODELS / f"ppo_{rig_id.split('/')[-1]}.zip"
        if model.is_file():  # RL trained with the rig's effects randomised (the rig family: a rig per episode)
            trained = (Variant("ppo", options=(("model_path", str(model.relative_to(ROOT))),), label=RL_RIG),)
            out[f"rl_{name}"] = EvalConfig((rig_id,), FAMILIES, seeds, trained, duration)
    return out


@dataclass
class Runs:
    rows: dict[str, list[dict[str, str]]]
    n_resumed: int
    wall_s: float
    smoke: bool


def run(page: PageRun) -> Runs:
    parts_run = PartRuns(page)
    parts_run.evaluate(parts(page.smoke))
    return Runs(parts_run.rows, parts_run.n_resumed, parts_run.wall_s, page.smoke)


# -- reading the rows ---------------------------------------------------------------------------------------------
def score(row: dict[str, str]) -> float:
    """The row's tracking error (``report.quality_column``: RMSE on steps, nRMSE otherwise); inf for a failure."""
    if row["failed"] or row.get("diverged") in ("True", "true", "1"):
        return math.inf
    return number(row[quality_column(row["reference"])])


def tv_per_step(row: dict[str, str]) -> float:
    """The largest input's total variation per step [input units per step]."""
    steps = max(number(row["steps"]) - 1.0, 1.0)
    values = [number(v) for k, v in row.items() if k.startswith("total_variation_") and v != ""]
    return max(values) / steps if values else math.nan


def by_key(rows: list[dict[str, str]]) -> dict[tuple[str, str], dict[int, dict[str, str]]]:
    """{(variant label or agent, reference): {seed: row}}."""
    out: dict[tuple[str, str], dict[int, dict[str, str]]] = defaultdict(dict)
    for r in rows:
        label = json.loads(r["spec"]).get("label") or r["variant"]
        out[(label, r["reference"])][int(r["seed"])] = r
    return out


def ratios(ideal: dict[int, dict[str, str]], rig: dict[int, dict[str, str]], fn: Any = score) -> np.ndarray:
    """Per seed, fn(rig) / fn(ideal) (the same reference and start: the rig is drawn last)."""
    seeds = sorted(set(ideal) & set(rig))
    return np.array([fn(rig[s]) / fn(ideal[s]) if fn(ideal[s]) > 0 else math.nan for s in seeds])


def g(x: float, digits: int = 3) -> str:
    if not math.isfinite(x):
        return "fails" if x == math.inf else "–"
    return f"{x:.{digits}g}"


def mean_median(values: list[float]) -> tuple[float, float]:
    a = np.array(values, float)
    if a.size == 0:
        return math.nan, math.nan
    if not np.all(np.isfinite(a)):
        return math.inf, float(np.median(a)) if np.isfinite(np.median(a)) else math.inf
    return float(a.mean()), float(np.median(a))


def comparison(runs: Runs, name: str) -> tuple[list[str], dict[str, Any]]:
    """Section 2's table of one plant: ideal against rig, per agent over the families."""
    ideal, rig = by_key(runs.rows[f"ideal_{name}"]), by_key(runs.rows[f"rig_{name}"])
    lines = [
        "| agent | ideal error (mean / median) | rig error (mean / median) | rig / ideal, median rig | worst rig "
        "| TV per step ideal → rig | TV ratio | failed on the rig | survives (≤ 2x error or ≤ 0.01, ≤ 3x TV) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    data: dict[str, Any] = {}
    for a in AGENTS:
        e_i, e_r, rr, tv_i, tv_r, fails = [], [], [], [], [], 0
        for ref in FAMILIES:
            i, r = ideal.get((a, ref), {}), rig.get((a, ref), {})
            e_i += [score(x) for x in i.values()]
            e_r += [score(x) for x in r.values()]
            rr += list(ratios(i, r))
            tv_i += [tv_per_step(x) for x in i.values()]
            tv_r += [tv_per_step(x) for x in r.values()]
            fails += sum(1 for x in r.values() if not math.isfinite(score(x)))
        if not e_i:
            continue
        mi, di = mean_median(e_i)
        mr, dr = mean_median(e_r)
        ratio_med = float(np.median(rr)) if rr else math.nan
        worst = float(np.max(rr)) if rr else math.nan
        tvi, tvr = float(np.nanmean(tv_i)), float(np.nanmean(tv_r))
        survives = fails == 0 and (ratio_med <= BREAKS or dr <= FLOOR) and tvr <= TV_BOUND * tvi
        data[a] = {
            "ideal_mean": mi, "ideal_median": di, "rig_mean": mr, "rig_median": dr, "ratio_median": ratio_med,
            "ratio_worst": worst, "tv_ideal": tvi, "tv_rig": tvr, "failed": fails, "survives": survives,
        }  # fmt: skip
        lines.append(
            f"| {a} | {g(mi)} / {g(di)} | {g(mr)} / {g(dr)} | {g(ratio_med)} | {g(worst)} | {g(tvi)} → {g(tvr)} "
            f"| {g(tvr / tvi if tvi > 0 else math.nan)} | {fails} of {len(e_r)} | {'yes' if survives else '**no**'} |"
        )
    return lines, data


def ranking(data: dict[str, Any]) -> tuple[list[str], list[str]]:
    ideal = sorted(data, key=lambda a: data[a]["ideal_median"])
    rig = sorted(data, key=lambda a: (data[a]["failed"], data[a]["rig_median"]))
    return ideal, rig


def step_table(runs: Runs, name: str) -> list[str]:
    """The step family's response on the ideal env and the rig: overshoot, settling time, steady offset."""
    ideal, rig = by_key(runs.rows[f"ideal_{name}"]), by_key(runs.rows[f"rig_{name}"])
    lines = [
        "| agent | overshoot [%] ideal → rig | settling time [s] ideal → rig | steady offset [%] ideal → rig |",
        "|---|---|---|---|",
    ]

    def col(rows: dict[int, dict[str, str]], prefix: str) -> float:
        vals = [number(v) for r in rows.values() for k, v in r.items() if k.startswith(prefix)]
        vals = [abs(v) for v in vals if math.isfinite(v)]
        return float(np.median(vals)) if vals else math.nan

    for a in AGENTS:
        i, r = ideal.get((a, "step"), {}), rig.get((a, "step"), {})
        if not i:
            continue
        cells = [f"{g(col(i, p))} → {g(col(r, p))}" for p in ("overshoot_pct_", "settling_time_", "steady_offset_pct_")]
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return lines


def effects_table(
    runs: Runs, name: str, plant: Any
) -> tuple[list[str], dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Section 3: per effect and agent the median over seeds and references of (error with the effect) / (ideal
    error), from the same seeds of the ideal part."""
    ideal, eff = by_key(runs.rows[f"ideal_{name}"]), by_key(runs.rows[f"effects_{name}"])
    groups = effects_of(plant) + ("all (the rig)",)
    rig = by_key(runs.rows[f"rig_{name}"])
    table: dict[str, dict[str, float]] = {}
    level: dict[str, dict[str, float]] = {}  # the median error with the effect
    for e in groups:
        table[e], level[e] = {}, {}
        for a in FEW:
            rr: list[float] = []
            errors: list[float] = []
            for ref in EFFECT_REFERENCES:
                i = {s: x for s, x in ideal.get((a, ref), {}).items() if s in EFFECT_SEEDS}
                r = rig.get((a, ref), {}) if e.startswith("all") else eff.get((f"{a} | {e}", ref), {})
                r = {s: x for s, x in r.items() if s in EFFECT_SEEDS}
                rr += list(ratios(i, r))
                errors += [score(x) for x in r.values()]
            table[e][a] = float(np.median(rr)) if rr else math.nan
            level[e][a] = float(np.median(errors)) if errors else math.nan
    lines = [
        "| effect | " + " | ".join(FEW) + " | breaks (> 2x) | degrades least |",
        "|---|" + "---|" * (len(FEW) + 2),
    ]
    for e in groups:
        row = table[e]
        broken = [a for a in FEW if row[a] > BREAKS and not level[e][a] <= FLOOR]
        finite = {a: v for a, v in row.items() if math.isfinite(v)}
        least = min(finite, key=lambda a: finite[a]) if finite else "–"
        cells = [f"**{g(row[a], 2)}**" if a in broken else g(row[a], 2) for a in FEW]
        lines.append(f"| {e} | " + " | ".join(cells) + f" | {', '.join(broken) or 'none'} | {least} |")
    return lines, table, level


def sweeps_table(runs: Runs, name: str) -> tuple[list[str], dict[str, Any]]:
    """Section 4: each agent's error at each level of each effect (median over seeds), the level where it stops
    working (its error above 2x its ideal one)."""
    ideal, sw = by_key(runs.rows[f"ideal_{name}"]), by_key(runs.rows[f"sweeps_{name}"])
    lines: list[str] = []
    data: dict[str, Any] = {}
    for s, (_, levels, _) in SWEEPS.items():
        scale = 1000.0 if "[ms]" in s else 1.0
        lines += [f"**{s}**", "", "| agent | ideal | " + " | ".join(f"{lv * scale:g}" for lv in levels)
                  + " | stops working at |", "|---|---|" + "---|" * (len(levels) + 1)]  # fmt: skip
        data[s] = {}
        for a in FEW:
            base = [score(x) for k, x in ideal.get((a, SWEEP_REFERENCE), {}).items() if k in SWEEP_SEEDS]
            b = float(np.median(base)) if base else math.nan
            vals = []
            for lv in levels:
                rows = sw.get((f"{a} | {s} = {lv:g}", SWEEP_REFERENCE), {})
                v = [score(x) for x in rows.values()]
                vals.append(float(np.median(v)) if v else math.nan)
            stop = next(
                (lv * scale for lv, v in zip(levels, vals, strict=True) if not (v <= BREAKS * b or v <= FLOOR)), None
            )
            data[s][a] = {"ideal": b, "levels": list(levels), "errors": vals, "stops_at": stop}
            lines.append(
                f"| {a} | {g(b)} | " + " | ".join(g(v) for v in vals) + f" | {'–' if stop is None else f'{stop:g}'} |"
            )
        lines.append("")
    return lines, data


def fixes_table(runs: Runs, name: str) -> list[str]:
    """Section 5: each fix on the rig against the agent's default: median error, the fix's error over the ideal one
    (per seed), TV per step (the ideal env's in brackets), failures."""
    if f"fixes_{name}" not in runs.rows:
        return ["(no fix is available in this version: the agents have no estimator options)"]
    rig, ideal = by_key(runs.rows[f"rig_{name}"]), by_key(runs.rows[f"ideal_{name}"])
    fx = by_key(sum((runs.rows.get(f"{part}_{name}", []) for part in ("fixes", "rl", "identified")), []))
    lines = [
        "| agent | fix | rig error, default → fix (median) | fix / ideal (median per seed) "
        "| TV per step, default → fix (ideal) | failed |",
        "|---|---|---|---|---|---|",
    ]
    fixes = [(label, tuple(by_agent)) for label, by_agent in FIXES] + [(RL_RIG.split(" | ")[1], ("ppo",))]
    fixes += [(label, MODEL_BASED) for label in IDENTIFIED]
    for label, names in fixes:
        for a in names:
            key = f"{a} | {label}"
            d = [x for ref in FAMILIES for x in rig.get((a, ref), {}).values()]
            f = [x for ref in FAMILIES for x in fx.get((key, ref), {}).values()]
            if not f:
                continue
            rr = [v for ref in FAMILIES for v in ratios(ideal.get((a, ref), {}), fx.get((key, ref), {}))]
            ed, ef = mean_median([score(x) for x in d])[1], mean_median([score(x) for x in f])[1]
            td, tf = float(np.nanmean([tv_per_step(x) for x in d])), float(np.nanmean([tv_per_step(x) for x in f]))
            ti = float(np.nanmean([tv_per_step(x) for ref in FAMILIES for x in ideal.get((a, ref), {}).values()]))
            fails = sum(1 for x in f if not math.isfinite(score(x)))
            ratio = float(np.median(rr)) if rr else math.nan
            lines.append(
                f"| {a} | {label} | {g(ed)} → {g(ef)} | {g(ratio)} | {g(td)} → {g(tf)} ({g(ti)}) "
                f"| {fails} of {len(f)} |"
            )
    return lines


def fix_rows(runs: Runs, name: str) -> dict[str, list[dict[str, Any]]]:
    """Per agent: its default on the rig and every fix of it, each with (error / ideal per seed, median), TV per
    step over the ideal one, failures and whether it survives (the comparison's bounds)."""
    ideal, rig = by_key(runs.rows[f"ideal_{name}"]), by_key(runs.rows[f"rig_{name}"])
    fx = by_key(sum((runs.rows.get(f"{part}_{name}", []) for part in ("fixes", "rl", "identified")), []))
    labels = [label for label, _ in FIXES] + [RL_RIG.split(" | ")[1], *IDENTIFIED]
    out: dict[str, list[dict[str, Any]]] = {}
    for a in AGENTS:
        cases = [("default", rig, a)] + [(label, fx, f"{a} | {label}") for label in labels]
        out[a] = []
        for label, source, key in cases:
            rows = [x for ref in FAMILIES for x in source.get((key, ref), {}).values()]
            if not rows:
                continue
            rr = [v for ref in FAMILIES for v in ratios(ideal.get((a, ref), {}), source.get((key, ref), {}))]
            tv_i = float(np.nanmean([tv_per_step(x) for ref in FAMILIES for x in ideal.get((a, ref), {}).values()]))
            tv = float(np.nanmean([tv_per_step(x) for x in rows]))
            err = mean_median([score(x) for x in rows])[1]
            fails = sum(1 for x in rows if not math.isfinite(score(x)))
            ratio = float(np.median(rr)) if rr else math.nan
            ok = fails == 0 and (ratio <= BREAKS or err <= FLOOR) and tv <= TV_BOUND * tv_i
            out[a].append({"fix": label, "ratio": ratio, "error": err, "tv_ratio": tv / tv_i, "failed": fails,
                           "survives": ok})  # fmt: skip
    return out


def survival_lines(
    runs: Runs, name: str, effects: dict[str, dict[str, float]], levels: dict[str, dict[str, float]]
) -> tuple[list[str], dict[str, Any]]:
    """Section 6: which naive agent survives the rig, with which fix (the best surviving one, by error), and for the
    others the effects that break them alone (section 3's table: why)."""
    rows = fix_rows(runs, name)
    lines = [
        f"Bounds: the error within {BREAKS:g}x the ideal one (median per seed) or below {FLOOR:g}, the input's "
        f"total variation within {TV_BOUND:g}x, no failure.",
        "",
        "| agent | naive on the rig: error ratio, TV ratio | survives | the best fix that survives "
        "| its error ratio, TV ratio | broken alone by (section 3) |",
        "|---|---|---|---|---|---|",
    ]
    for a, cases in rows.items():
        if not cases or cases[0]["fix"] != "default":
            continue
        d = cases[0]
        good = [c for c in cases[1:] if c["survives"]]
        best = min(good, key=lambda c: c["error"]) if good else None
        fixed = "–" if d["survives"] else (best["fix"] if best else "**none of the fixes**")
        numbers = f"{g(best['ratio'])}, {g(best['tv_ratio'])}" if best and not d["survives"] else "–"
        why = [e for e in effects if not e.startswith("all") and a in effects[e] and effects[e][a] > BREAKS
               and not levels[e][a] <= FLOOR]  # fmt: skip
        lines.append(f"| {a} | {g(d['ratio'])}, {g(d['tv_ratio'])} | {'yes' if d['survives'] else '**no**'} "
                     f"| {fixed} | {numbers} | {', '.join(why) or '–'} |")  # fmt: skip
    return lines, rows


def snmpc_lines(runs: Runs, name: str, effects: dict[str, dict[str, float]]) -> list[str]:
    """Section 7: SnMPC against nMPC and gnmpc effect by effect, and SnMPC's horizon on the ideal env and the
    rig (median per seed of rig / ideal error)."""
    ideal_id, rig_id, _ = PLANTS[name]
    lines = ["| effect | snmpc | nmpc | gnmpc |", "|---|---|---|---|"]
    for e, row in effects.items():
        lines.append(f"| {e} | {g(row['snmpc'], 2)} | {g(row['nmpc'], 2)} | {g(row['gnmpc'], 2)} |")
    rows = runs.rows.get(f"snmpc_{name}", [])
    ideal = by_key([r for r in rows if r["env"] == ideal_id] + runs.rows[f"ideal_{name}"])
    rig = by_key([r for r in rows if r["env"] == rig_id] + runs.rows[f"rig_{name}"])
    default = agents.plant_horizon("snmpc", gym_task(ideal_id))
    lines += ["", "| SnMPC horizon [samples] | ideal error (median) | rig error (median) | rig / ideal per seed |",
              "|---|---|---|---|"]  # fmt: skip
    for n in sorted({*SNMPC_HORIZONS, default}):
        key = "snmpc" if n == default else f"snmpc | horizon {n}"
        e_i = [score(x) for ref in FAMILIES for x in ideal.get((key, ref), {}).values()]
        e_r = [score(x) for ref in FAMILIES for x in rig.get((key, ref), {}).values()]
        rr = [v for ref in FAMILIES for v in ratios(ideal.get((key, ref), {}), rig.get((key, ref), {}))]
        if e_i:
            mark = " (default)" if n == default else ""
            lines.append(
                f"| {n}{mark} | {g(mean_median(e_i)[1])} | {g(mean_median(e_r)[1])} | {g(float(np.median(rr)))} |"
            )
    return lines


def gym_task(env_id: str) -> Any:
    import gymnasium as gym

    return gym.make(env_id).unwrapped.task


SNMPC_TEXT = (
    "SnMPC computes one input change, held over its horizon, as the least-squares fit of its step responses to the "
    "predicted error over the whole horizon (no move suppression, no second move). An error in the measured "
    "velocity moves its free response by about dv t, and a single move held over Nu samples answers it with a "
    "gain that falls with Nu (the fit weighs the late samples, where the step response is large); nMPC's two "
    "moves and gnmpc's full move sequence answer the early samples at once. The claim tested: if the single "
    "long move is what buys the robustness, a shorter SnMPC horizon must lose it on the rig."
)


def effect_figure(tables: dict[str, dict[str, dict[str, float]]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tables), figsize=(7.5 * len(tables), 5.5), squeeze=False)
    fig.subplots_adjust(wspace=0.4)  # room for the second panel's effect names
    for ax, (name, table) in zip(axes[0], tables.items(), strict=True):
        effects = list(table)
        m = np.array([[table[e][a] for a in FEW] for e in effects])
        im = ax.imshow(np.log2(np.clip(m, 0.25, 64)), cmap="RdYlGn_r", vmin=-1, vmax=4, aspect="auto")
        ax.set_xticks(range(len(FEW)), FEW, rotation=45, ha="right")
        ax.set_yticks(range(len(effects)), effects)
        for i in range(len(effects)):
            for j in range(len(FEW)):
                ax.text(j, i, g(m[i, j], 2), ha="center", va="center", fontsize=7)
        ax.set_title(f"{name}: error with the effect / ideal error (median)")
    fig.colorbar(im, ax=axes[0].tolist(), label="log2 ratio")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def rig_table(plant: Any) -> list[str]:
    """Section 1: the plant's rig family (ranges and sources)."""
    rig = plant.rig
    lines = ["| field | unit | lab rig | range drawn per episode | source |", "|---|---|---|---|---|"]
    for f in rigs.FIELDS:
        lab = getattr(rig.lab, f)
        if f not in rig.ranges and lab == getattr(rigs.IDEAL, f):
            continue
        rng = rig.ranges.get(f)
        text = "–" if rng is None else (str(_json(rng)) + (" (log)" if f in rig.log else ""))
        lines.append(f"| `{f}` | {rigs.UNITS[f]} | {_json(lab)} | {text} | {rig.sources.get(f, '')} |")
    return lines


def render(page: PageRun, info: dict, runs: Runs) -> tuple[str, dict[str, Any]]:
    n = sum(len(r) for r in runs.rows.values())
    failed = sum(1 for rs in runs.rows.values() for r in rs if r["failed"])
    out = [
        "# Sim to real: the agents on the rig",
        "",
        "*Generated by `make sim-to-real` (`python scripts/sim_to_real.py " + page.command + "`): "
        f"{n} episodes ({failed} failed), {runs.wall_s / 60:.1f} min on this machine, {runs.n_resumed} resumed from "
        f"earlier runs; commit {commit_label(info)}; {versions_text()}.*",
        "",
    ]
    if runs.smoke:
        out += ["**Smoke run (seed 0, 1 s episodes): a pipeline check, not results.**", ""]
    out += [
        "The rig ids (`nmpc_gym/TwoLinkArmRig-v0`, `nmpc_gym/InvertedPendulumRig-v0`) run the plant's task "
        "(references, limits, cost, observation layout) on a rig drawn per episode from the ranges below "
        "(`nmpc_gym.realism`; the effects and their order are on the [Environments page](envs.md#the-rig)). "
        "Every agent here is **naive**: the nominal model, state feedback on the observed state, no delay "
        'compensation, PID without its derivative filter (`estimator="none", delay_compensation=0`, '
        "`derivative_cutoff=0`): this page measures what the rig does to a controller that ignores it. The "
        'defaults (`estimator="auto"`) and the lab workflow (identify the rig, then `agents.make(..., '
        "identified=...)`) are measured on [the lab workflow page](rig_ready.md). The RL agents are the models "
        "trained on the ideal env. "
        "Seed s runs the same reference and initial state on the ideal env and on rig s, so every ratio below "
        "is per seed. Error: nRMSE (RMSE on the step family); TV: the largest input's total variation per step.",
        "",
        "Not in this page: the full NMPC `nlmpc` (about 20 ms per act(): too slow for this many episodes; `rti` is "
        "its real-time iteration). RL trained on the rig (PPO on the rig id: domain randomisation over the effect "
        "ranges) is in section 5 where its model ships (`agents/models/ppo_<rig id>.zip`).",
        "",
    ]
    data: dict[str, Any] = {"comparison": {}, "effects": {}, "sweeps": {}}
    tables = {}
    for name, (_, _, plant) in PLANTS.items():
        out += [f"## The {name}", "", "### 1. The rig", ""] + rig_table(plant) + [""]
        lines, comp = comparison(runs, name)
        data["comparison"][name] = comp
        ideal_rank, rig_rank = ranking(comp)
        out += [f"### 2. Ideal env against the rig ({len(SEEDS)} rigs per family, families {', '.join(FAMILIES)})", ""]
        out += lines + [""]
        out += [f"Ranking by median error, ideal: {' < '.join(ideal_rank)}.", "",
                f"Ranking on the rig (failures last): {' < '.join(rig_rank)}.", ""]  # fmt: skip
        out += ["Step response (median over the step family's seeds):", ""] + step_table(runs, name) + [""]
        lines, table, levels = effects_table(runs, name, plant)
        tables[name] = table
        data["effects"][name] = table
        out += [f"### 3. Effect by effect ({len(EFFECT_SEEDS)} seeds, {', '.join(EFFECT_REFERENCES)})", "",
                "Median over seeds of (error with the effect) / (ideal error); **bold**: the effect breaks the agent "
                f"(more than {BREAKS:g}x and an error above {FLOOR:g}).",
                ""]  # fmt: skip
        out += lines + ["", "![effects](sim_to_real_effects.png)", ""]
        lines, sweeps = sweeps_table(runs, name)
        data["sweeps"][name] = sweeps
        out += [f"### 4. Severity sweeps ({SWEEP_REFERENCE}, seeds {list(SWEEP_SEEDS)}; median error)", "",
                f"An agent stops working at the first level where its error passes {BREAKS:g}x its ideal one and "
                f"{FLOOR:g}.", ""] + lines  # fmt: skip
        out += ["### 5. What fixes what (on the rig)", ""] + fixes_table(runs, name) + [""]
        lines, survival = survival_lines(runs, name, table, levels)
        data.setdefault("survival", {})[name] = survival
        out += ["### 6. Naive agents that survive the rig", ""] + lines + [""]
        out += ["### 7. Why SnMPC holds (the paper's claim, tested)", "", SNMPC_TEXT, ""]
        out += snmpc_lines(runs, name, table) + [""]
    made = ", ".join(sorted({made_at(page.runs / k) for k in runs.rows}))
    note = code_note([page.runs / k for k in runs.rows])
    out += ["## Provenance", "", f"Run directories: `{shown_path(page.runs)}` (each `run.json` holds its "
            f"configuration, seeds, versions and code fingerprint); made at {made}."
            + (f" {note}" if note else "")]  # fmt: skip
    if not runs.smoke or page.docs != Path("docs"):
        effect_figure(tables, page.docs / "sim_to_real_effects.png")
    return "\n".join(out) + "\n", data


def main(argv: list[str] | None = None) -> int:
    page = parse_page_run(argv, __doc__.splitlines()[0], "sim_to_real", "seed 0 and 1 s episodes: a pipeline check")
    info = git_commit()
    runs = run(page)
    page.docs.mkdir(parents=True, exist_ok=True)
    text, data = render(page, info, runs)
    (page.docs / "sim_to_real.md").write_text(text)
    (page.docs / "sim_to_real.json").write_text(json.dumps(data, indent=1, default=float))
    print(f"wrote {page.docs / 'sim_to_real.md'} ({runs.wall_s / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
