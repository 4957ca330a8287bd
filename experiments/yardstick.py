"""Regenerate docs/yardstick.md: the paper's schemes against the full NMPC (``make yardstick``).

    python scripts/yardstick.py [--workers 2] [--executor local|ray] [--runs runs/yardstick] [--docs docs]

One run of every comparison of the paper's schemes with the full NMPC, so that each README number about ``nlmpc``,
``rti`` and ``gnmpc`` comes out of the project with its seeds, commit and versions:

1. quality: PID, PIDnMPC, SnMPC, nMPC, gnmpc, rti and nlmpc (default options: the tracking cost)
   on the fixed references and the seeded families, perfect models;
2. model error: nMPC, gnmpc, rti and nlmpc with the mismatch field 20 % too large;
3. the task cost: gnmpc, rti and nlmpc with ``cost="task"`` on the families, against every agent of 1,
   and nlmpc at N = 100 where its default horizon is not the lowest (horizon truncation);
4. compute: act() times of the agents of 1 in the same run (with ``--workers`` processes side by side);
5. references the input limits cannot follow (functions of this module, named in the run directories as
   ``experiments.yardstick:pendulum_sine_1_0`` etc., seed 0): nMPC and SnMPC with and without their limits
   plan, against PID, PIDnMPC and the full NMPC;
6. the limits plan on the references of 1 (nMPC and SnMPC with ``limit_mode=False``): what it costs there.

Every part is a run directory of ``nmpc_gym.evaluation.runner.evaluate``; rerunning resumes them. It also
redraws docs/frontier.png (the README's figure) from part 1.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime, UTC

import numpy as np


import nmpc_gym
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
from nmpc_gym.evaluation.provenance import git_commit, versions
from nmpc_gym.evaluation.report import column_mean, frontier_figure, number
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.references import FAMILIES, FIXED


ENVS = tuple(nmpc_gym.ENV_IDS)
SEEDS = (0, 1, 2)  # the fixed trajectories: a seed only moves the initial state
FAMILY_SEEDS = tuple(range(10))  # the seeded families: a seed draws the member (3 were too few: VdP sine)
# the fixed trajectories the yardstick runs: nmpc_gym.references.FIXED but chirp (it predates chirp; adding it
# would change the configuration of the recorded runs)
YARDSTICK_FIXED = tuple(r for r in FIXED if r != "chirp")
QUALITY_AGENTS = ("pid", "pidnmpc", "snmpc", "nmpc", "gnmpc", "rti", "nlmpc")
FULL = ("gnmpc", "rti", "nlmpc")
MISMATCH = 1.2
MISMATCH_AGENTS = ("nmpc", "gnmpc", "rti", "nlmpc")
MISMATCH_REFS = ("sine_fixed", "irregular_fixed", "sine", "irregular", "random")
SMOOTH = ("sine_fixed", "sine")
TASK = (("cost", "task"),)
NO_LIMITS_PLAN = (("limit_mode", False),)
HANGING = np.array([-np.pi / 2, 0.0])
PEND, VDP, ARM = ENVS


# references the limits cannot follow: (env, label, r(t)); module-level functions, so that a run directory names
# them ("experiments.yardstick:pendulum_sine_1_0") and every worker imports them
def pendulum_sine_1_0(t):
    return np.array([0.4 * np.sin(2 * np.pi * 1.0 * t)])


def pendulum_sine_1_3(t):
    return np.array([0.4 * np.sin(2 * np.pi * 1.3 * t)])


def pendulum_sine_1_5(t):
    return np.array([0.35 * np.sin(2 * np.pi * 1.5 * t)])


def vanderpol_sine_1_5(t):
    return np.array([1.5 * np.sin(2 * np.pi * 1.5 * t)])


def arm_sines_1_2(t):
    return HANGING + 0.6 * np.array([np.sin(2 * np.pi * 1.2 * t), np.sin(2 * np.pi * 1.2 * t + 1.0)])


def arm_sines_1_4(t):
    return HANGING + np.array([0.7 * np.sin(2 * np.pi * t), 0.5 * np.sin(2 * np.pi * 1.4 * t)])


INFEASIBLE = (
    (PEND, "pendulum 0.4 sin(2π·1.0 t) (just feasible)", pendulum_sine_1_0),
    (PEND, "pendulum 0.4 sin(2π·1.3 t)", pendulum_sine_1_3),
    (PEND, "pendulum 0.35 sin(2π·1.5 t)", pendulum_sine_1_5),
    (VDP, "Van der Pol 1.5 sin(2π·1.5 t)", vanderpol_sine_1_5),
    (ARM, "arm hanging + 0.6 (sin 2π·1.2 t, sin(2π·1.2 t + 1))", arm_sines_1_2),
    (ARM, "arm hanging + (0.7 sin 2π t, 0.5 sin 2π·1.4 t)", arm_sines_1_4),
)
INFEASIBLE_AGENTS = (
    ("PID", "pid", {}),
    ("PIDnMPC", "pidnmpc", {}),
    ("SnMPC, no limits plan", "snmpc", {"limit_mode": False}),
    ("SnMPC", "snmpc", {}),
    ("nMPC, no limits plan", "nmpc", {"limit_mode": False}),
    ("nMPC", "nmpc", {}),
    ("gnmpc", "gnmpc", {}),
    ("rti", "rti", {}),
    ("nlmpc", "nlmpc", {}),
)


def cost(rows: list[dict[str, str]]) -> float:
    """Mean episode cost: minus the return (the env's summed stage cost)."""
    return -column_mean(rows, "return")


def group(rows: list[dict[str, str]]) -> dict[tuple[str, str, str], list[dict[str, str]]]:
    """{(env, reference, variant): rows}; variant: the agent, then " +20%" (model error) and its options."""
    out = defaultdict(list)
    for r in rows:
        if r["failed"]:
            continue
        out[(r["env"], r["reference"], variant_key(Variant.from_json(r["spec"])))].append(r)
    return out


def variant_key(variant: Variant) -> str:
    """The agent, then " +20%" (model error) and its options; the preview is not part of it."""
    options = "".join(f" {k}={v}" for k, v in variant.options)
    return variant.agent + (" +20%" if variant.mismatch != 1.0 else "") + options


def g(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{x:.3g}"


def yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def short(env: str) -> str:
    return env.split("/")[-1].removesuffix("-v0")


def reference_name(fn) -> str:
    """The name a run directory stores for a reference function of this module."""
    return f"{__name__}:{fn.__name__}"


def infeasible_configs(duration: float | None) -> dict[str, EvalConfig]:
    """Part 5: one run per plant, its references (callables by name) x the agents of INFEASIBLE_AGENTS, seed 0."""
    variants = tuple(
        Variant(name, options=tuple(options.items()), label=col) for col, name, options in INFEASIBLE_AGENTS
    )
    return {
        f"infeasible_{short(env)}": EvalConfig(
            (env,), tuple(reference_name(fn) for e, _, fn in INFEASIBLE if e == env), (0,), variants, duration
        )
        for env in ENVS
    }


def infeasible_rows(rows: list[dict[str, str]]) -> list[dict]:
    """Part 5's table rows: per reference, each agent's nRMSE (the worst output)."""
    by = {(r["reference"], r["variant"]): number(r["nrmse_worst"]) for r in rows if not r["failed"]}
    out = []
    for env_id, label, fn in INFEASIBLE:
        row: dict = {"env": env_id, "reference": label}
        row.update({col: by.get((reference_name(fn), col), math.nan) for col, _, _ in INFEASIBLE_AGENTS})
        out.append(row)
    return out


HORIZON_VARIANTS = (  # (column, variant); the preview covers nlmpc's 100 samples for both
    ("nlmpc N=100", Variant("nlmpc", options=(("cost", "task"), ("horizon", 100)), preview=100)),
    ("gnmpc default N", Variant("gnmpc", options=TASK, preview=100)),
)


def horizon_configs(
    cases: list[tuple[str, str]], seeds: tuple[int, ...], duration: float | None
) -> dict[str, EvalConfig]:
    """nlmpc with the task cost at N = 100 (preview 100) on ``cases``, where at its default horizon it is not the
    lowest cost: horizon truncation. gnmpc at its default in the same envs checks that the episodes are those of
    part 3."""
    variants = tuple(v for _, v in HORIZON_VARIANTS)
    return {
        f"horizon_{short(env)}": EvalConfig((env,), tuple(r for e, r in cases if e == env), seeds, variants, duration)
        for env in ENVS
        if any(e == env for e, _ in cases)
    }


def horizon_rows(cases: list[tuple[str, str]], rows: list[dict[str, str]]) -> list[dict]:
    """Per case, the mean episode cost of each variant of HORIZON_VARIANTS."""
    by = group(rows)
    return [
        {"env": env, "reference": ref, **{col: cost(by[(env, ref, variant_key(v))]) for col, v in HORIZON_VARIANTS}}
        for env, ref in cases
    ]


@dataclass(frozen=True)
class Runs:
    """The yardstick's run directories, read back: rows per part, grouped rows and the derived tables."""

    rows: dict[str, list[dict[str, str]]]
    by: dict[tuple[str, str, str], list[dict[str, str]]]
    infeasible: list[dict]
    horizon: list[dict]
    seeds: tuple[int, ...]
    family_seeds: tuple[int, ...]
    n_resumed: int
    wall_s: float


def parts(family_seeds: tuple[int, ...], seeds: tuple[int, ...], duration: float | None) -> dict[str, EvalConfig]:
    """Sections 1-4 and 7's run directories."""
    fixed_mismatch = tuple(r for r in MISMATCH_REFS if r in FIXED)
    family_mismatch = tuple(r for r in MISMATCH_REFS if r not in FIXED)
    quality = tuple(Variant(a) for a in QUALITY_AGENTS)
    wrong = tuple(Variant(a, mismatch=MISMATCH) for a in MISMATCH_AGENTS)
    no_plan = tuple(Variant(a, options=NO_LIMITS_PLAN) for a in ("nmpc", "snmpc"))
    return {
        "quality_families": EvalConfig(ENVS, FAMILIES, family_seeds, quality, duration),
        "quality_fixed": EvalConfig(ENVS, YARDSTICK_FIXED, seeds, quality, duration),
        "mismatch_families": EvalConfig(ENVS, family_mismatch, family_seeds, wrong, duration),
        "mismatch_fixed": EvalConfig(ENVS, fixed_mismatch, seeds, wrong, duration),
        "task": EvalConfig(ENVS, FAMILIES, family_seeds, tuple(Variant(a, options=TASK) for a in FULL), duration),
        "limits_families": EvalConfig(ENVS, FAMILIES, family_seeds, no_plan, duration),
        "limits_fixed": EvalConfig(ENVS, YARDSTICK_FIXED, seeds, no_plan, duration),
    }


def run(page: PageRun) -> Runs:
    """Run (or resume) every part, then the horizon-truncation check where section 3 needs it."""
    seeds, family_seeds, duration = ((0,), (0,), 1.0) if page.smoke else (SEEDS, FAMILY_SEEDS, None)
    parts_run = PartRuns(page)
    rows = parts_run.rows
    parts_run.evaluate(parts(family_seeds, seeds, duration))
    parts_run.evaluate(infeasible_configs(duration), " (references the limits cannot follow)")
    infeasible = infeasible_rows([r for name, rs in rows.items() if name.startswith("infeasible_") for r in rs])
    by = group([r for rs in rows.values() for r in rs])
    truncated = [
        (env, ref)
        for env in ENVS
        for ref in FAMILIES
        if cost(by[(env, ref, "nlmpc cost=task")]) > min(cost(by[(env, ref, a)]) for a in QUALITY_AGENTS)
    ]
    print(f"horizon truncation: {truncated}", flush=True)
    parts_run.evaluate(horizon_configs(truncated, family_seeds, duration))
    horizon = horizon_rows(truncated, [r for name, rs in rows.items() if name.startswith("horizon_") for r in rs])
    return Runs(
        rows=rows,
        by=by,
        infeasible=infeasible,
        horizon=horizon,
        seeds=seeds,
        family_seeds=family_seeds,
        n_resumed=parts_run.n_resumed,
        wall_s=parts_run.wall_s,
    )


def mean_of(by: dict, env: str, ref: str, variant: str, column: str = "nrmse_worst") -> float:
    return column_mean(by[(env, ref, variant)], column)


def quality_table(by: dict) -> tuple[list[str], dict]:
    """Section 1: every agent's tracking error, perfect models (target: nlmpc <= 0.2x nMPC on sine and irregular)."""
    lines = [
        "| plant | reference | " + " | ".join(QUALITY_AGENTS) + " | nlmpc / nMPC | ≤ 0.2× |",
        "|---|---|" + "---|" * (len(QUALITY_AGENTS) + 2),
    ]
    data = {}
    for env in ENVS:
        for ref in YARDSTICK_FIXED + FAMILIES:
            vals = {
                a: mean_of(by, env, ref, a, "rmse_worst" if ref.startswith("step") else "nrmse_worst")
                for a in QUALITY_AGENTS
            }
            ratio = vals["nlmpc"] / vals["nmpc"]
            target = yes(ratio <= 0.2) if ref.startswith(("sine", "irregular")) else ""
            data[f"{short(env)} {ref}"] = vals
            lines.append(
                f"| {short(env)} | {ref} | "
                + " | ".join(g(vals[a]) for a in QUALITY_AGENTS)
                + f" | {g(ratio)} | {target} |"
            )
    return lines, data


def rti_table(by: dict) -> list[str]:
    """Section 2: rti against nlmpc, episode cost on the smooth references."""
    lines = [
        "| plant | reference | rti cost | nlmpc cost | rti / nlmpc − 1 | within 10 % |",
        "|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        for ref in SMOOTH:
            a, b = cost(by[(env, ref, "rti")]), cost(by[(env, ref, "nlmpc")])
            lines.append(
                f"| {short(env)} | {ref} | {g(a)} | {g(b)} | {100 * (a / b - 1):+.2f} % | {yes(a <= 1.1 * b)} |"
            )
    return lines


def task_table(by: dict, horizon: list[dict]) -> tuple[list[str], dict]:
    """Section 3: nlmpc with the task cost against every other agent; rti and gnmpc solving the same problem."""
    long = {(r["env"], r["reference"]): r for r in horizon}
    lines = [
        "| plant | family | nlmpc task, default N | lowest other agent | at or below | nlmpc task, N = 100 | "
        "at or below | rti task vs nlmpc task | gnmpc task vs nlmpc task |",
        "|---" * 9 + "|",
    ]
    data = {}
    for env in ENVS:
        for ref in FAMILIES:
            own = cost(by[(env, ref, "nlmpc cost=task")])
            others = {a: cost(by[(env, ref, a)]) for a in QUALITY_AGENTS}
            best = min((v, a) for a, v in others.items() if math.isfinite(v))
            rt, gn = cost(by[(env, ref, "rti cost=task")]), cost(by[(env, ref, "gnmpc cost=task")])
            n100 = long[(env, ref)]["nlmpc N=100"] if (env, ref) in long else math.nan
            data[f"{short(env)} {ref}"] = {
                "nlmpc cost=task": own,
                "nlmpc cost=task N=100": n100,
                "rti cost=task": rt,
                "gnmpc cost=task": gn,
                **others,
            }
            lines.append(
                f"| {short(env)} | {ref} | {g(own)} | {g(best[0])} ({best[1]}) | {yes(own <= best[0])} | "
                f"{g(n100)} | {yes(n100 <= best[0]) if math.isfinite(n100) else ''} | "
                f"{100 * (rt / own - 1):+.2f} % | {100 * (gn / own - 1):+.2f} % |"
            )
    return lines, data


def mismatch_tables(by: dict) -> list[str]:
    """Section 4: gnmpc against nlmpc (target: within 2x, true model and +20 %), then nMPC beside nlmpc."""
    lines = [
        "| plant | reference | gnmpc | nlmpc | ratio | gnmpc +20 % | nlmpc +20 % | ratio | within 2× |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        for ref in MISMATCH_REFS:
            a, b = mean_of(by, env, ref, "gnmpc"), mean_of(by, env, ref, "nlmpc")
            c, d = mean_of(by, env, ref, "gnmpc +20%"), mean_of(by, env, ref, "nlmpc +20%")
            lines.append(
                f"| {short(env)} | {ref} | {g(a)} | {g(b)} | {a / b:.2f} | {g(c)} | {g(d)} | {c / d:.2f} | "
                f"{yes(a <= 2 * b and c <= 2 * d)} |"
            )
    lines += ["", "| plant | reference | nMPC | nMPC +20 % | nlmpc | nlmpc +20 % |", "|---|---|---|---|---|---|"]
    for env in ENVS:
        for ref in MISMATCH_REFS:
            cells = (mean_of(by, env, ref, v) for v in ("nmpc", "nmpc +20%", "nlmpc", "nlmpc +20%"))
            lines.append(f"| {short(env)} | {ref} | " + " | ".join(g(c) for c in cells) + " |")
    return lines


def compute_table(by: dict) -> tuple[list[str], dict]:
    """Section 5: act() times of section 1's episodes, in the same run."""
    lines = [
        "| plant | agent | act() p50 [ms] | p95 (worst episode) | max | steps over dt | rti p50 / this p50 |",
        "|---|---|---|---|---|---|---|",
    ]
    data = {}
    for env in ENVS:
        rti_p50 = float(
            np.median([number(r["ct_p50_ms"]) for ref in YARDSTICK_FIXED + FAMILIES for r in by[(env, ref, "rti")]])
        )
        for a in QUALITY_AGENTS:
            rs = [r for ref in YARDSTICK_FIXED + FAMILIES for r in by[(env, ref, a)]]
            p50 = float(np.median([number(r["ct_p50_ms"]) for r in rs]))
            p95 = max(number(r["ct_p95_ms"]) for r in rs)
            mx = max(number(r["ct_max_ms"]) for r in rs)
            miss, steps = sum(int(number(r["deadline_misses"])) for r in rs), sum(int(number(r["steps"])) for r in rs)
            data[f"{short(env)} {a}"] = {"p50_ms": p50, "p95_ms": p95, "max_ms": mx, "misses": miss, "steps": steps}
            lines.append(
                f"| {short(env)} | {a} | {p50:.4f} | {p95:.3f} | {mx:.2f} | {miss} of {steps} | {rti_p50 / p50:.1f} |"
            )
    return lines, data


def limits_feasible_table(by: dict) -> tuple[list[str], dict]:
    """Section 7: the limits plan on references the limits can follow (target: at most 5 % worse)."""
    lines = [
        "| plant | reference | nMPC without → with the limits plan | change | SnMPC without → with | change |",
        "|---|---|---|---|---|---|",
    ]
    data = {}
    worst_change = 0.0
    for env in ENVS:
        for ref in YARDSTICK_FIXED + FAMILIES:
            col = "rmse_worst" if ref.startswith("step") else "nrmse_worst"
            cells = []
            for a in ("nmpc", "snmpc"):
                off, on = mean_of(by, env, ref, f"{a} limit_mode=False", col), mean_of(by, env, ref, a, col)
                change = 100 * (on / off - 1)
                worst_change = max(worst_change, change)
                data[f"{short(env)} {ref} {a}"] = {"off": off, "on": on}
                cells.append(f"{g(off)} → {g(on)} | {change:+.1f} %")
            lines.append(f"| {short(env)} | {ref} | " + " | ".join(cells) + " |")
    return lines + ["", f"Largest loss: {worst_change:+.1f} % (target: at most +5 %)."], data


def infeasible_table(infeasible: list[dict]) -> list[str]:
    """Section 6: references the input limits cannot follow."""
    cols = [c for c, _, _ in INFEASIBLE_AGENTS]
    lines = [
        "| reference | " + " | ".join(cols) + " | nMPC / nlmpc | SnMPC / nlmpc |",
        "|---|" + "---|" * (len(cols) + 2),
    ]
    for row in infeasible:
        lines.append(
            f"| {row['reference']} | "
            + " | ".join(g(row[c]) for c in cols)
            + f" | {row['nMPC'] / row['nlmpc']:.2f} | {row['SnMPC'] / row['nlmpc']:.2f} |"
        )
    return lines


def _head(page: PageRun, info: dict, runs: Runs, failed: int) -> list[str]:
    """The page's title, its provenance (command, commit, episodes, run directories, versions) and what its numbers
    are."""
    created = sorted({made_at(page.runs / name) for name in runs.rows})
    n, resumed = sum(len(rs) for rs in runs.rows.values()), runs.n_resumed
    note = code_note([page.runs / name for name in runs.rows])
    return [
        "# The full-NMPC yardstick" + (" (SMOKE RUN: seed 0, 1 s episodes; not results)" if page.smoke else ""),
        "",
        f"Generated by `make yardstick` (`python scripts/yardstick.py {page.command}`) on {datetime.now(UTC).date()} "
        f"from commit `{commit_label(info)}`: {n} episodes "
        f"({failed} failed), {n - resumed} of them run by this invocation in {runs.wall_s / 60:.1f} min on this "
        f"machine{f' ({resumed} resumed from the run directories of an earlier one)' if resumed else ''}; "
        f"run directories created at {', '.join(f'`{c}`' for c in created)}; seeds {list(runs.family_seeds)} "
        f"on the families, {list(runs.seeds)} on the fixed trajectories; versions " + versions_text() + ". Run "
        f"directories (metrics.csv, episodes, run.json) in `{shown_path(page.runs)}/`." + (f" {note}" if note else ""),
        "",
        "nRMSE: RMSE(y − r) / std(r) of the worst output after the first 0.5 s (on steps, where std(r) = 0 after "
        "the step, the RMSE); cost: minus the return (the env's summed stage cost Σ Q (y − r)² + R u²); means "
        "over the seeds. `*_fixed` are the fixed trajectories, `step`, `sine`, `irregular` and `random` the "
        "seeded families (a seed draws the member). Default options everywhere (the prediction horizons per plant, "
        "[agents](agents.md#default-prediction-horizons); nlmpc, rti and gnmpc: the tracking cost).",
        "",
    ]


def render(page: PageRun, info: dict, runs: Runs) -> tuple[str, dict]:
    """The page's markdown and its JSON data."""
    by = runs.by
    failed = sum(r["failed"] for rs in runs.rows.values() for r in rs)
    quality, quality_data = quality_table(by)
    task, task_data = task_table(by, runs.horizon)
    compute, compute_data = compute_table(by)
    limits_feasible, limits_data = limits_feasible_table(by)
    data: dict = {
        "commit": info,
        "versions": versions(),
        "seeds": runs.seeds,
        "family_seeds": runs.family_seeds,
        "smoke": page.smoke,
        "wall_s": runs.wall_s,
        "failed": failed,
        "resumed": runs.n_resumed,
        "quality": quality_data,
        "task": task_data,
        "compute": compute_data,
        "limits_plan_feasible": limits_data,
        "infeasible": runs.infeasible,
        "horizon": runs.horizon,
    }
    text = [
        *_head(page, info, runs, failed),
        "## 1. Tracking quality, perfect models",
        "",
        *quality,
        "",
        "## 2. `rti` (one SQP iteration) against `nlmpc` (IPOPT to convergence): episode cost",
        "",
        *rti_table(by),
        "",
        '## 3. `cost="task"`: the exact episode cost over the horizon',
        "",
        'nlmpc with `cost="task"` (the env\'s stage cost summed over its horizon) against the lowest mean episode '
        "cost of every agent of section 1; N = 100 (with `preview=100`) on every case where its default N is not the "
        "lowest, to show horizon truncation; last columns rti and gnmpc with the task cost against nlmpc's (the same "
        "problem solved by one iteration).",
        "",
        *task,
        "",
        "Check: gnmpc with the task cost in the preview-100 envs (same episodes?) against section 3's: "
        + ", ".join(
            f"{short(h['env'])} {h['reference']} {g(h['gnmpc default N'])} vs "
            f"{g(cost(by[(h['env'], h['reference'], 'gnmpc cost=task')]))}"
            for h in runs.horizon
        )
        + ".",
        "",
        "## 4. `gnmpc` against `nlmpc`, perfect model and the mismatch field 20 % too large",
        "",
        "The mismatch field: pendulum m, Van der Pol mu, arm m2, in every model-based agent's model.",
        "",
        *mismatch_tables(by),
        "",
        "## 5. Compute in the same run",
        "",
        f"act() times of section 1's episodes ({page.workers} worker processes side by side on this 2-core "
        "machine, so p95 and max include the other worker's interference); dt = 10 ms.",
        "",
        *compute,
        "",
        "## 6. References the input limits cannot follow",
        "",
        'Seed 0, 6 s, nRMSE of the worst output after 0.5 s; "no limits plan" is `limit_mode=False`, the '
        "paper's behaviour.",
        "",
        *infeasible_table(runs.infeasible),
        "",
        "## 7. The limits plan on the references the limits can follow",
        "",
        "nMPC and SnMPC with `limit_mode=False` (the paper's behaviour) and with the default limits plan, on "
        "the references of section 1 (on steps the RMSE). The Van der Pol families start most members with a "
        "saturated jump, which triggers the plan.",
        "",
        *limits_feasible,
        "",
        "## Quality against compute",
        "",
        "![quality-compute frontier](frontier.png)",
        "",
    ]
    return "\n".join(text), data


def main(argv: list[str] | None = None) -> int:
    page = parse_page_run(
        argv,
        __doc__.splitlines()[0],
        "yardstick",
        "seed 0 and 1 s episodes: checks the pipeline in a minute; not for publishing",
    )
    info = git_commit()
    runs = run(page)
    text, data = render(page, info, runs)
    page.docs.mkdir(parents=True, exist_ok=True)
    (page.docs / "yardstick.md").write_text(text)
    (page.docs / "yardstick.json").write_text(json.dumps(data, indent=1, default=float))
    frontier_figure(
        [r for r in runs.rows["quality_families"] + runs.rows["quality_fixed"] if not r["failed"]],
        page.runs / "quality_families" / "episodes",
        page.docs / "frontier.png",
    )
    print(f"wrote {page.docs / 'yardstick.md'} ({runs.wall_s / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
