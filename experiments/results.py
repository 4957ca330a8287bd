"""Regenerate docs/results.md and its figures (``make results``; about 25 min on 2 cores).

    python scripts/results.py [--workers 2] [--executor local|ray] [--runs runs/results] [--docs docs]

Runs (or resumes) the studies shipped in ``studies/`` (results.toml: the nominal comparison and the
mismatch / true-plant sweeps; results_dt.toml: the control-period sweep), the RL checks (the RL agents, PID
and nMPC on the held-out chirp, the arm's Cartesian paths and with a constant input disturbance) and PPO
across its training seeds, then writes the page from their run directories. The page records the commit,
the command and the versions that produced it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import json
import math
import shutil
import time
from collections import defaultdict
from datetime import datetime, UTC
from pathlib import Path

import numpy as np


import agents
import nmpc_gym
from experiments.cli import Execution, run_study, training_costs
from experiments.pages import PageRun, code_note, commit_label, parse_page_run, versions_text
from experiments.rl.offnominal import DISTURBANCE, disturbance_of, infeasible_references
from experiments.rl.report import BOOTSTRAP_REPS
from nmpc_gym.evaluation.executors import make_executor
from nmpc_gym.evaluation.provenance import git_commit, versions
from nmpc_gym.evaluation.report import (
    column_mean,
    number,
    quality_column,
    read_rows,
    summary_markdown,
    write_figures,
)
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.study import Study
from nmpc_gym.evaluation.study_report import sweep_report
from nmpc_gym.references import FAMILIES

ROOT = Path(__file__).resolve().parents[1]

STUDIES = ("results", "results_dt")
ARM = "nmpc_gym/TwoLinkArm-v0"
RL_PURE = ("ppo", "ppo_dr")  # the pure-RL agents, each held to every target
RL_RESIDUAL = "ppo_residual"
RL_CHECK_AGENTS = ("pid", "nmpc", *RL_PURE, RL_RESIDUAL)
RL_CHECK_SEEDS = tuple(range(10))
DISTURBANCE_REFS = ("sine", "irregular")
TARGET_REFS = ("sine", "irregular")  # the off-nominal targets' references
PLANT_FACTORS = (0.7, 1.3)  # the true plant's mismatch field in the targets (the main study's plant sweep)
SEED_FAMILIES = FAMILIES  # the references of the RL seed report
DR_AGENTS = ("ppo_dr", "ppo", "nmpc", "gnmpc")  # the true-plant sweep's break-even table


def nominal(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [r for r in rows if Variant.from_json(r["spec"]) == Variant(Variant.from_json(r["spec"]).agent)]


def rl_checks(
    run: Path, executor, seeds: tuple[int, ...], duration: float | None, accept_changed_code: bool = False
) -> list[dict[str, str]]:
    """The RL agents, PID and nMPC on the held-out chirp (every plant), the arm's circle and figure8, with a
    constant input disturbance (every plant; rows carry ``check`` = "disturbance") and on the yardstick's
    references the input limits cannot follow (seed 0: they are fixed; ``check`` = "beyond").
    ``accept_changed_code``: resume run directories other code made (``evaluate``)."""
    rows = []
    for envs, refs in ((tuple(nmpc_gym.ENV_IDS), ("chirp",)), ((ARM,), ("circle", "figure8"))):
        config = EvalConfig(
            envs=envs,
            references=refs,
            seeds=seeds,
            duration=duration,
            variants=tuple(Variant(a) for a in RL_CHECK_AGENTS),
        )
        rows += evaluate(
            config,
            run / f"rl_{'_'.join(refs)}",
            agents.make,
            executor=executor,
            accept_changed_code=accept_changed_code,
        )
    for env in nmpc_gym.ENV_IDS:
        d = disturbance_of(env)
        config = EvalConfig(
            envs=(env,),
            references=DISTURBANCE_REFS,
            seeds=seeds,
            duration=duration,
            variants=tuple(Variant(a, input_disturbance=d, label=a) for a in RL_CHECK_AGENTS),
        )
        rows += [
            dict(r, check="disturbance")
            for r in evaluate(
                config,
                run / f"rl_disturbance_{env.split('/')[-1]}_{'_'.join(DISTURBANCE_REFS)}",
                agents.make,
                executor=executor,
                accept_changed_code=accept_changed_code,
            )
        ]
        config = EvalConfig(
            envs=(env,),
            references=infeasible_references(env),
            seeds=(0,),
            duration=duration,
            variants=tuple(Variant(a) for a in RL_CHECK_AGENTS),
        )
        rows += [
            dict(r, check="beyond")
            for r in evaluate(
                config,
                run / f"rl_beyond_{env.split('/')[-1]}",
                agents.make,
                executor=executor,
                accept_changed_code=accept_changed_code,
            )
        ]
    return rows


def _stats(rows: list[dict[str, str]], col: str) -> tuple[float, float]:
    vals = [v for v in (float(r[col]) if r[col] not in ("", "nan") else math.nan for r in rows) if math.isfinite(v)]
    return (float(np.mean(vals)), float(np.median(vals))) if vals else (math.nan, math.nan)


def rl_targets(main_rows: list[dict[str, str]], check_rows: list[dict[str, str]]) -> list[str]:
    """The RL targets for both pure-RL agents of each plant and for the residual agent: the
    nominal and off-nominal ones against nMPC under the same condition, the random family against PID, the held-out
    references no worse than PID; each with the measured means and medians and whether it holds on both."""
    by = defaultdict(list)
    for r in nominal([r for r in main_rows if not r["failed"]]):
        by[(r["env"], r["reference"], r["variant"])].append(r)
    for r in main_rows:  # the plant sweep's ends: the true plant's mismatch field changed, every model nominal
        spec = Variant.from_json(r["spec"])
        for f in PLANT_FACTORS:
            if not r["failed"] and spec == Variant(spec.agent, plant_factors=((None, f),)):
                by[(r["env"], f"{r['reference']}+plant x{f:g}", spec.agent)].append(r)
    for r in check_rows:
        if not r["failed"]:
            check = r.get("check")
            key = (
                f"{r['reference']}+dist"
                if check == "disturbance"
                else "beyond"
                if check == "beyond"
                else r["reference"]
            )
            by[(r["env"], key, r["variant"])].append(r)
    lines = [
        "| plant | agent | target | agent mean / median | reference mean / median | holds (mean, median) |",
        "|---|---|---|---|---|---|",
    ]

    def add(
        env: str, agent: str, target: str, ref: str, other: str, col: str, factor: float, strict: bool = False
    ) -> None:
        (am, amed), (om, omed) = _stats(by[(env, ref, agent)], col), _stats(by[(env, ref, other)], col)
        div = sum(r["diverged"] == "True" for r in by[(env, ref, agent)])
        cmp = (lambda x, y: x < factor * y) if strict else (lambda x, y: x <= factor * y)
        ok = [cmp(am, om) and div == 0, cmp(amed, omed) and div == 0]
        lines.append(
            f"| {env.split('/')[-1]} | {agent} | {target}{f' ({div} diverged)' if div else ''} | "
            f"{am:.4g} / {amed:.4g} | {other} {om:.4g} / {omed:.4g} | "
            + ", ".join("yes" if o else "**no**" for o in ok)
            + " |"
        )

    for env in nmpc_gym.ENV_IDS:
        held = ["chirp"] + (["circle", "figure8"] if env == ARM else [])
        for rl in RL_PURE:  # both pure-RL agents, every target (no picking)
            for ref in TARGET_REFS:
                add(env, rl, f"{ref}: nRMSE <= 1.5x nMPC's", ref, "nmpc", "nrmse_worst", 1.5)
            for ref in TARGET_REFS:
                add(
                    env,
                    rl,
                    f"{ref}+dist: nRMSE <= 2x nMPC's (same disturbance)",
                    f"{ref}+dist",
                    "nmpc",
                    "nrmse_worst",
                    2.0,
                )
            for f in PLANT_FACTORS:
                for ref in TARGET_REFS:
                    key = f"{ref}+plant x{f:g}"
                    add(env, rl, f"{key}: nRMSE <= 2x nMPC's (models nominal)", key, "nmpc", "nrmse_worst", 2.0)
            add(env, rl, "beyond the limits: nRMSE <= 1.5x nMPC's", "beyond", "nmpc", "nrmse_worst", 1.5)
            add(env, rl, "random: nRMSE <= 0.5x PID's", "random", "pid", "nrmse_worst", 0.5)
            offsets = [
                max(
                    (float(r[c]) for c in r if c.startswith("steady_offset_pct_") and r[c] not in ("", "nan")),
                    default=math.nan,
                )
                for r in by[(env, "step", rl)]
            ]
            off, off_med = (float(np.mean(offsets)), float(np.median(offsets))) if offsets else (math.nan, math.nan)
            lines.append(
                f"| {env.split('/')[-1]} | {rl} | step: steady offset < 2 % (worst output, last 1 s) | "
                f"{off:.3g} / {off_med:.3g} | 2 | "
                + ", ".join("yes" if v < 2 else "**no**" for v in (off, off_med))
                + " |"
            )
            for ref in held:
                add(env, rl, f"{ref}: no worse than PID", ref, "pid", "nrmse_worst", 1.0)
        for ref in [*SEED_FAMILIES, *held, *(f"{r}+dist" for r in DISTURBANCE_REFS)]:
            add(
                env,
                RL_RESIDUAL,
                f"{ref}: no worse than its base (PID)",
                ref,
                "pid",
                quality_column(ref.removesuffix("+dist")),
                1.0,
            )
        add(env, RL_RESIDUAL, "random: better than its base (PID)", "random", "pid", "nrmse_worst", 1.0, strict=True)
    return lines


def seed_models(env_id: str) -> list[Path]:
    """The shipped PPO (training seed 0) and its sibling seeds (agents/models/seeds)."""
    from agents.rl import MODEL_DIR, default_model_path

    stem = default_model_path("ppo", env_id).stem
    return [default_model_path("ppo", env_id)] + sorted((MODEL_DIR / "seeds").glob(f"{stem}_seed*.zip"))


def rl_seed_report(
    run: Path,
    executor,
    seeds: tuple[int, ...],
    duration: float | None,
    figdir: Path,
    accept_changed_code: bool = False,
) -> tuple[list[str], list[dict[str, str]], dict]:
    """PPO across its training seeds: IQM / mean with stratified bootstrap CIs (rliable) over training
    seeds x evaluation episodes per plant and family, and the learning curves with bands.
    ``accept_changed_code``: resume run directories other code made (``evaluate``)."""
    from agents.rl import read_metadata
    from experiments.rl.report import learning_curves_figure, seed_statistics

    lines = [
        "| plant | family | training seeds | IQM [95 % CI] | mean [95 % CI] | worst seed's mean | nMPC mean |",
        "|---|---|---|---|---|---|---|",
    ]
    groups, all_rows, data = {}, [], {}
    for env in nmpc_gym.ENV_IDS:
        paths = [p for p in seed_models(env) if p.is_file()]
        if not paths:
            continue
        metas = [read_metadata(p) for p in paths]
        groups[f"ppo {env.split('/')[-1]}"] = metas
        specs = [
            Variant("ppo", options=(("model_path", str(p.relative_to(ROOT))),), label=f"ppo seed{m['seed']}")
            for p, m in zip(paths, metas, strict=True)
        ] + [Variant("nmpc")]
        config = EvalConfig(
            envs=(env,), references=SEED_FAMILIES, seeds=seeds, duration=duration, variants=tuple(specs)
        )
        rows = evaluate(
            config,
            run / f"rl_seeds_{env.split('/')[-1]}",
            agents.make,
            executor=executor,
            accept_changed_code=accept_changed_code,
        )
        all_rows += rows
        for ref in SEED_FAMILIES:
            col = quality_column(ref)
            cells = {
                (r["variant"], int(r["seed"])): number(r[col]) if not r["failed"] else math.nan
                for r in rows
                if r["reference"] == ref
            }
            mat = np.array([[cells.get((sp.name, s), math.nan) for s in seeds] for sp in specs[:-1]])
            nmpc = column_mean([r for r in rows if r["variant"] == "nmpc" and r["reference"] == ref], col)
            if len(mat) < 2 or not np.isfinite(mat).all():
                why = "one training seed" if len(mat) < 2 else "failed or non-finite episodes"
                lines.append(f"| {env.split('/')[-1]} | {ref} | {len(paths)} | n/a ({why}) | | | {nmpc:.4f} |")
                continue
            st = seed_statistics({"ppo": mat})["ppo"]
            data[f"{env}/{ref}"] = st
            lines.append(
                f"| {env.split('/')[-1]} | {ref}{' (RMSE)' if ref == 'step' else ''} | {st['runs']} | "
                f"{st['iqm']:.4f} [{st['iqm_lo']:.4f}, {st['iqm_hi']:.4f}] | {st['mean']:.4f} "
                f"[{st['mean_lo']:.4f}, {st['mean_hi']:.4f}] | {st['worst_seed_mean']:.4f} | {nmpc:.4f} |"
            )
    if groups:
        learning_curves_figure(groups, figdir / "rl_learning_curves.png")
    return lines, all_rows, data


def dr_break_even(main_rows: list[dict[str, str]]) -> list[str]:
    """The true-plant sweep: ppo_dr (trained with the mismatch field randomised +-30 %) against PPO and the
    MPCs with their nominal models, mean / median nRMSE over the sine, irregular and random families."""
    by = defaultdict(list)
    for r in main_rows:
        spec = Variant.from_json(r["spec"])
        if (
            r["failed"]
            or r["reference"] == "step"
            or dataclasses.replace(spec, plant_factors=()) != Variant(spec.agent)
        ):  # the true-plant axis only
            continue
        factor = spec.plant_factors[0][1] if spec.plant_factors else 1.0
        by[(r["env"], factor, spec.agent)].append(r)
    lines = [
        "| plant | true plant x | "
        + " | ".join(f"{a} mean / median" for a in DR_AGENTS)
        + " | ppo_dr better than (mean and median) |",
        "|---" * (len(DR_AGENTS) + 3) + "|",
    ]
    for env in nmpc_gym.ENV_IDS:
        for f in sorted({k[1] for k in by if k[0] == env}):
            st = {a: _stats(by[(env, f, a)], "nrmse_worst") for a in DR_AGENTS}
            if not by[(env, f, "ppo_dr")]:
                continue
            beats = [a for a in DR_AGENTS[1:] if st["ppo_dr"][0] < st[a][0] and st["ppo_dr"][1] < st[a][1]]
            lines.append(
                f"| {env.split('/')[-1]} | {f:g} | "
                + " | ".join(f"{st[a][0]:.4f} / {st[a][1]:.4f}" for a in DR_AGENTS)
                + f" | {', '.join(beats) or '-'} |"
            )
    return lines


def demote(markdown: str, levels: int = 1) -> str:
    """Headings one level deeper, to nest a generated report under a section of the page."""
    return "\n".join("#" * levels + line if line.startswith("#") else line for line in markdown.splitlines())


def copy_figures(src: list[Path], dest: Path) -> list[str]:
    dest.mkdir(parents=True, exist_ok=True)
    names = []
    for p in src:
        if p.is_file():
            shutil.copy(p, dest / p.name)
            names.append(p.name)
    return names


@dataclass(frozen=True)
class PageData:
    """What the page is computed from: the studies' and the RL checks' rows (all from run directories)."""

    main_study: Study
    dt_study: Study
    main_rows: list[dict[str, str]]
    dt_rows: list[dict[str, str]]
    check_rows: list[dict[str, str]]
    check_seeds: tuple[int, ...]
    seed_lines: list[str]
    seed_rows: list[dict[str, str]]
    seed_data: dict
    wall_s: float


def run(page: PageRun) -> PageData | int:
    """Run (or resume) the studies and the RL checks; an exit code if a study fails."""
    t0 = time.perf_counter()
    page.runs.mkdir(parents=True, exist_ok=True)
    if page.rerun:
        print(f"--rerun {' '.join(page.rerun)}: {page.forget_reruns()} episodes dropped", flush=True)
    for name in STUDIES:
        study = Study.from_toml(ROOT / "studies" / f"{name}.toml")
        if page.smoke:
            study = dataclasses.replace(
                study, seeds=(0,), duration=1.0, agents=tuple(a for a in study.agents if a in RL_CHECK_AGENTS)
            )
        execution = Execution(
            page.runs / name,
            workers=page.workers,
            executor=page.executor,
            accept_changed_code=page.accept_changed_code,
        )
        code = run_study(study, execution)
        if code != 0:
            return code
    executor = make_executor(page.executor, page.workers)
    check_seeds, duration = ((0,), 1.0) if page.smoke else (RL_CHECK_SEEDS, None)
    check_rows = rl_checks(page.runs, executor, check_seeds, duration, page.accept_changed_code)
    figdir = page.docs / "results"
    if figdir.exists():
        shutil.rmtree(figdir)
    seed_lines, seed_rows, seed_data = rl_seed_report(
        page.runs, executor, check_seeds, duration, figdir, page.accept_changed_code
    )
    wall = time.perf_counter() - t0
    main_run, dt_run = page.runs / "results", page.runs / "results_dt"
    return PageData(
        main_study=Study.from_toml(main_run / "study.toml"),
        dt_study=Study.from_toml(dt_run / "study.toml"),
        main_rows=read_rows(main_run),
        dt_rows=read_rows(dt_run),
        check_rows=check_rows,
        check_seeds=check_seeds,
        seed_lines=seed_lines,
        seed_rows=seed_rows,
        seed_data=seed_data,
        wall_s=wall,
    )


def page_figures(page: PageRun, data: PageData) -> list[str]:
    """The page's figures in docs/results/: representative episodes and the frontier (nominal point), the
    sweeps' and the RL seeds' figures; returns the names present."""
    main_run, dt_run = page.runs / "results", page.runs / "results_dt"
    tmp = page.runs / "page_figures"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / "episodes").symlink_to((main_run / "episodes").resolve())
    figs = write_figures(tmp, nominal(data.main_rows), seed=0)
    figdir = page.docs / "results"
    copied = copy_figures(
        [f for f in figs if "irregular" in f.name or f.name == "frontier.png"]
        + sorted((main_run / "sweeps").glob("*.png"))
        + sorted((dt_run / "sweeps").glob("*.png")),
        figdir,
    )
    return copied + [p.name for p in figdir.glob("rl_*.png")]


def render(page: PageRun, info: dict, data: PageData, copied: list[str]) -> tuple[str, dict]:
    """The page's markdown and its JSON data."""
    main_run, dt_run = page.runs / "results", page.runs / "results_dt"
    main_study, dt_study = data.main_study, data.dt_study
    nominal_rows = nominal(data.main_rows)
    sweep_text, sweep_data = sweep_report(main_run, main_study, data.main_rows, agents)
    dt_text, dt_data = sweep_report(dt_run, dt_study, data.dt_rows, agents)
    n_main, n_dt, n_check = len(data.main_rows), len(data.dt_rows), len(data.check_rows) + len(data.seed_rows)
    failed = sum(r["failed"] for r in data.main_rows + data.dt_rows + data.check_rows + data.seed_rows)

    def fig(name: str, alt: str) -> str:
        return f"![{alt}](results/{name})" if name in copied else f"*({name} missing)*"

    env_names = [e.split("/")[-1] for e in nmpc_gym.ENV_IDS]
    lines = [
        "# Results" + (" (SMOKE RUN: one seed, 1 s episodes; not results)" if page.smoke else ""),
        "",
        f"Generated by `make results` (`python scripts/results.py {page.command}`) on {datetime.now(UTC).date()} "
        f"from commit `{commit_label(info)}`; "
        f"{n_main + n_dt + n_check} episodes ({failed} failed) in {data.wall_s / 60:.1f} min on this machine "
        f"({page.workers} workers). Studies: `studies/results.toml`, `studies/results_dt.toml` (each saved in its run "
        "directory with metrics.csv, episodes and run.json); versions: "
        + versions_text()
        + "."
        + (f" {note}" if (note := code_note(page.runs)) else ""),
        "",
        "References are the seeded families (a seed draws the reference, see the README), so the 95 % "
        "bootstrap intervals cover references as well as initial states. nRMSE is the worst output's "
        "RMSE(y - r) / std(r) after the first 0.5 s; lower is better.",
        "",
        "## 1. Comparison at the nominal point (perfect models)",
        "",
        demote(summary_markdown(nominal_rows, training_costs(main_study.config(agents))).split("\n", 2)[2]),
        "",
        "## 2. Quality against compute",
        "",
        fig("frontier.png", "quality-compute frontier"),
        "",
        "## 3. Robustness: model mismatch and true-plant changes",
        "",
        "`mismatch` scales the mismatch field (pendulum m, Van der Pol mu, arm m2) in the MPC agents' models "
        "with the plant nominal; `plant` scales it in the true plant with every model nominal (the axis on which "
        "the RL agents, which have no model, compare).",
        "",
        *[fig(f"{e}_{s}.png", f"{e} {s}") for e in env_names for s in ("mismatch", "plant")],
        "",
        demote(sweep_text.split("\n", 4)[4]),
        "",
        "## 4. Control period: where each agent stops fitting",
        "",
        "Horizons and preview held constant in seconds; the tables give each agent's median p95 act() time at "
        "each period and the smallest period it fits in (p95 act() <= dt).",
        "",
        *[fig(f"{e}_dt.png", f"{e} dt") for e in env_names],
        "",
        demote(dt_text.split("\n", 4)[4]),
        "",
        "## 5. One representative episode per plant (irregular, seed 0)",
        "",
        *[fig(f"{e}_irregular.png", f"{e} irregular") for e in env_names],
        "",
        *rl_section(data, fig),
    ]
    json_data = {
        "commit": info,
        "versions": versions(),
        "wall_s": data.wall_s,
        "sweeps": sweep_data,
        "dt": dt_data,
        "rl_seeds": data.seed_data,
        "studies": [dataclasses.asdict(main_study), dataclasses.asdict(dt_study)],
    }
    return "\n".join(lines), json_data


def rl_section(data: PageData, fig) -> list[str]:
    """Section 6: the RL agents against MPC (targets, training seeds, domain randomisation)."""
    return [
        "## 6. RL against MPC: the targets",
        "",
        "The RL agents: `ppo` (the tuned PPO on the native "
        "batch, [rl_tuning_ppo.md](rl_tuning_ppo.md)), `ppo_dr` (the same, trained with a constant input "
        "disturbance drawn per episode in +-0.15 x the limit and the errors and inputs of its last 4 periods as "
        "features: the levers chosen in [rl_offnominal.md](rl_offnominal.md)) and `ppo_residual` (a correction of "
        "at most 0.3 x the input limit added to PID). Both pure-RL agents are held to every target, the "
        "off-nominal ones against nMPC under the same condition (no softer reference); each claim is checked on "
        "the mean and on the median over the evaluation seeds "
        f"({len(data.main_study.seeds)} at the nominal point and on the true plant's mismatch field x0.7 and x1.3, "
        "section 3's plant sweep; "
        f"{len(data.check_seeds)} on the chirp, the arm's "
        f"paths and with a constant input disturbance of {DISTURBANCE:g} x the input limit, '+dist'; one each on "
        "the yardstick's references the input limits cannot follow, 'beyond the limits'). Training "
        "cost of each model: the compute table of section 1. `sac` (the earlier baseline: 240k steps on one env, "
        "40-60x nMPC's error on the sines) is an option of `agents.make` and the command lines, not a row here: "
        "an off-policy baseline trained that way is no comparison ([rl.md](rl.md)).",
        "",
        *rl_targets(data.main_rows, data.check_rows),
        "",
        "### PPO across training seeds",
        "",
        "The shipped PPO is training seed 0 (fixed in advance, not picked); seeds 1 and 2 are trained the same "
        "way (agents/models/seeds). IQM and mean with 95 % stratified bootstrap intervals (rliable, "
        f"{BOOTSTRAP_REPS} resamples) over training seeds x "
        "evaluation episodes (seeds 0-9).",
        "",
        *data.seed_lines,
        "",
        fig("rl_learning_curves.png", "learning curves over seeds"),
        "",
        "### Domain randomisation against MPC with a wrong model",
        "",
        "The true-plant axis of section 3 (every model nominal): where `ppo_dr` is better than PPO or the MPCs on "
        "both the mean and the median over the sine, irregular and random families.",
        "",
        *dr_break_even(data.main_rows),
        "",
        "The ablation of the training objective's levers: [rl_ablation.md](rl_ablation.md); of the off-nominal "
        "levers: [rl_offnominal.md](rl_offnominal.md); the budget curve: [rl_budget.md](rl_budget.md); the PPO "
        "search: [rl_tuning_ppo.md](rl_tuning_ppo.md).",
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    page = parse_page_run(
        argv,
        __doc__.splitlines()[0],
        "results",
        "one seed, 1 s episodes, PID/nMPC/RL only: checks the pipeline in a minute (the page then says so); "
        "not for publishing",
    )
    info = git_commit()  # before anything is written: the page's own files are not "uncommitted changes"
    data = run(page)
    if isinstance(data, int):
        return data
    copied = page_figures(page, data)
    text, json_data = render(page, info, data, copied)
    (page.docs / "results.md").write_text(text)
    (page.docs / "results.json").write_text(json.dumps(json_data, indent=1, default=float))
    print(
        f"wrote {page.docs / 'results.md'} and {len(copied)} figures in {page.docs / 'results'} "
        f"({data.wall_s / 60:.1f} min)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
