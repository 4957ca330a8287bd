"""Regenerate docs/results.md and its figures (``make results``; about 11 min on 2 cores).

    python scripts/results.py [--workers 2] [--executor local|ray] [--runs runs/results] [--docs docs]

Runs (or resumes) the studies shipped in ``studies/`` (results.toml: the nominal comparison and the
mismatch / true-plant sweeps; results_dt.toml: the control-period sweep) and the RL checks (SAC, PID and
nMPC on the held-out chirp and the arm's Cartesian paths), then writes the page from their run
directories. The page records the commit, the command and the versions that produced it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
import nmpc_gym  # noqa: E402
from agents.cli import sweep_main, training_costs  # noqa: E402
from nmpc_gym.evaluation.executors import make_executor  # noqa: E402
from nmpc_gym.evaluation.provenance import git_commit, versions  # noqa: E402
from nmpc_gym.evaluation.report import column_mean, read_rows, summary_markdown, write_figures  # noqa: E402
from nmpc_gym.evaluation.runner import AgentSpec, EvalConfig, evaluate, spec_from_json  # noqa: E402
from nmpc_gym.evaluation.study import Study, sweep_report  # noqa: E402

STUDIES = ("results", "results_dt")
ARM = "nmpc_gym/TwoLinkArm-v0"
RL_CHECK_AGENTS = ("pid", "nmpc", "sac")
RL_CHECK_SEEDS = tuple(range(10))


def nominal(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [r for r in rows if spec_from_json(r["spec"]) == AgentSpec(spec_from_json(r["spec"]).agent)]


def rl_checks(run: Path, executor, seeds: tuple[int, ...], duration: float | None) -> list[dict[str, str]]:
    """SAC, PID and nMPC on the chirp (every plant) and the arm's circle and figure8."""
    rows = []
    for envs, refs in ((tuple(nmpc_gym.ENV_IDS), ("chirp",)), ((ARM,), ("circle", "figure8"))):
        config = EvalConfig(envs=envs, references=refs, seeds=seeds, duration=duration,
                            agents=tuple(AgentSpec(a) for a in RL_CHECK_AGENTS))
        rows += evaluate(config, run / f"rl_{'_'.join(refs)}", agents.make, executor=executor)
    return rows


def rl_targets(main_rows: list[dict[str, str]], check_rows: list[dict[str, str]]) -> list[str]:
    """The issue's SAC targets, each with the measured numbers and whether it holds."""
    by = defaultdict(list)
    ok_rows = [r for r in main_rows if r["failed"] != "True"]
    for r in nominal(ok_rows) + [r for r in check_rows if r["failed"] != "True"]:
        by[(r["env"], r["reference"], r["agent"])].append(r)
    plant_rows = defaultdict(list)
    for r in ok_rows:
        spec = spec_from_json(r["spec"])
        if spec.plant_factors and spec.plant_factors[0][1] in (0.7, 1.3):
            plant_rows[(r["env"], spec.plant_factors[0][1], spec.agent)].append(r)
    lines = ["| plant | target | SAC | reference value | holds |", "|---|---|---|---|---|"]

    def add(env: str, target: str, sac: float, ref: float, ok: bool) -> None:
        lines.append(f"| {env.split('/')[-1]} | {target} | {sac:.4g} | {ref:.4g} | {'yes' if ok else '**no**'} |")

    for env in nmpc_gym.ENV_IDS:
        for ref in ("sine", "irregular"):
            s, m = column_mean(by[(env, ref, "sac")], "nrmse_worst"), column_mean(by[(env, ref, "nmpc")], "nrmse_worst")
            add(env, f"{ref}: nRMSE <= 3x nMPC's (ratio {s / m:.1f}x)", s, m, s <= 3 * m)
        s = column_mean(by[(env, "random", "sac")], "nrmse_worst")
        p = column_mean(by[(env, "random", "pid")], "nrmse_worst")
        add(env, f"random: nRMSE <= 0.6x PID's (ratio {s / p:.2f}x)", s, p, s <= 0.6 * p)
        offsets = [max((float(r[c]) for c in r if c.startswith("steady_offset_pct_") and r[c] not in ("", "nan")),
                       default=math.nan) for r in by[(env, "step", "sac")]]
        off = float(np.mean(offsets)) if offsets else math.nan
        add(env, "step: steady offset < 2 % of the step (worst output, last 1 s)", off, 2.0, off < 2.0)
        refs = ["step", "sine", "irregular", "random", "chirp"] + (["circle", "figure8"] if env == ARM else [])
        for ref in refs:
            col = "rmse_worst" if ref == "step" else "nrmse_worst"
            s, p = column_mean(by[(env, ref, "sac")], col), column_mean(by[(env, ref, "pid")], col)
            div = sum(r["diverged"] == "True" for r in by[(env, ref, "sac")])
            add(env, f"{ref}: no worse than PID ({col}), no divergence ({div} diverged)", s, p, s <= p and div == 0)
        for f in (0.7, 1.3):
            s = column_mean(plant_rows[(env, f, "sac")], "nrmse_worst")
            p = column_mean(plant_rows[(env, f, "pid")], "nrmse_worst")
            add(env, f"true plant x{f} (mismatch field): no worse than PID", s, p, s <= p)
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--executor", default="local")
    p.add_argument("--runs", type=Path, default=None, help="run directories (default runs/results, "
                   "runs/results_smoke with --smoke)")
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    p.add_argument("--smoke", action="store_true", help="one seed, 1 s episodes, PID/nMPC/SAC only: checks the "
                   "pipeline in a minute (the page then says so); not for publishing")
    args = p.parse_args(argv)
    info = git_commit()  # before anything is written: the page's own files are not "uncommitted changes"
    if args.runs is None:
        args.runs = ROOT / "runs" / ("results_smoke" if args.smoke else "results")
    t0 = time.perf_counter()
    args.runs.mkdir(parents=True, exist_ok=True)
    for name in STUDIES:
        path = ROOT / "studies" / f"{name}.toml"
        if args.smoke:
            study = Study.from_toml(path)
            small = dataclasses.replace(study, seeds=(0,), duration=1.0,
                                        agents=tuple(a for a in study.agents if a in RL_CHECK_AGENTS))
            path = args.runs / f"smoke_{name}.toml"
            path.write_text(small.to_toml())
        code = sweep_main(["--study", str(path), "--out", str(args.runs / name), "--workers", str(args.workers),
                           "--executor", args.executor])
        if code != 0:
            return code
    executor = make_executor(args.executor, args.workers)
    check_seeds = (0,) if args.smoke else RL_CHECK_SEEDS
    check_rows = rl_checks(args.runs, executor, check_seeds, 1.0 if args.smoke else None)
    wall = time.perf_counter() - t0

    figdir = args.docs / "results"
    if figdir.exists():
        shutil.rmtree(figdir)
    main_run, dt_run = args.runs / "results", args.runs / "results_dt"
    main_rows, dt_rows = read_rows(main_run), read_rows(dt_run)
    main_study, dt_study = Study.from_toml(main_run / "study.toml"), Study.from_toml(dt_run / "study.toml")
    nominal_rows = nominal(main_rows)
    # representative episodes (irregular, seed 0) and the frontier, from the nominal point only
    tmp = args.runs / "page_figures"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / "episodes").symlink_to((main_run / "episodes").resolve())
    figs = write_figures(tmp, nominal_rows, seed=0)
    sweep_text, sweep_data = sweep_report(main_run, main_study, main_rows, agents)
    dt_text, dt_data = sweep_report(dt_run, dt_study, dt_rows, agents)
    copied = copy_figures([f for f in figs if "irregular" in f.name or f.name == "frontier.png"]
                          + sorted((main_run / "sweeps").glob("*.png")) + sorted((dt_run / "sweeps").glob("*.png")),
                          figdir)
    commit = f"{str(info.get('commit'))[:10]}" + (" + uncommitted changes" if info.get("dirty") else "")
    n_main, n_dt, n_check = len(main_rows), len(dt_rows), len(check_rows)
    failed = sum(r["failed"] == "True" for r in main_rows + dt_rows + check_rows)

    def fig(name: str, alt: str) -> str:
        return f"![{alt}](results/{name})" if name in copied else f"*({name} missing)*"

    env_names = [e.split("/")[-1] for e in nmpc_gym.ENV_IDS]
    lines = [
        "# Results" + (" (SMOKE RUN: one seed, 1 s episodes; not results)" if args.smoke else ""), "",
        f"Generated by `make results` (`python scripts/results.py --workers {args.workers} --executor "
        f"{args.executor}`) on {datetime.now(timezone.utc).date()} from commit `{commit}`; "
        f"{n_main + n_dt + n_check} episodes ({failed} failed) in {wall / 60:.1f} min on this machine "
        f"({args.workers} workers). Studies: `studies/results.toml`, `studies/results_dt.toml` (each saved in its run "
        "directory with metrics.csv, episodes and run.json); versions: "
        + ", ".join(f"{k} {v}" for k, v in versions().items() if v) + ".", "",
        "References are the seeded families (a seed draws the reference, see the README), so the 95 % "
        "bootstrap intervals cover references as well as initial states. nRMSE is the worst output's "
        "RMSE(y - r) / std(r) after the first 0.5 s; lower is better.", "",
        "## 1. Comparison at the nominal point (perfect models)", "",
        demote(summary_markdown(nominal_rows, training_costs(main_study.config(agents))).split("\n", 2)[2]), "",
        "## 2. Quality against compute", "", fig("frontier.png", "quality-compute frontier"), "",
        "## 3. Robustness: model mismatch and true-plant changes", "",
        "`mismatch` scales the mismatch field (pendulum m, Van der Pol mu, arm m2) in the MPC agents' models "
        "with the plant nominal; `plant` scales it in the true plant with every model nominal (the axis on which "
        "SAC, which has no model, compares).", "",
        *[fig(f"{e}_{s}.png", f"{e} {s}") for e in env_names for s in ("mismatch", "plant")], "",
        demote(sweep_text.split("\n", 4)[4]), "",
        "## 4. Control period: where each agent stops fitting", "",
        "Horizons and preview held constant in seconds; the tables give each agent's median p95 act() time at "
        "each period and the smallest period it fits in (p95 act() <= dt).", "",
        *[fig(f"{e}_dt.png", f"{e} dt") for e in env_names], "",
        demote(dt_text.split("\n", 4)[4]), "",
        "## 5. One representative episode per plant (irregular, seed 0)", "",
        *[fig(f"{e}_irregular.png", f"{e} irregular") for e in env_names], "",
        "## 6. The SAC targets (issue 11)", "",
        f"Means over the seeds of the studies ({len(main_study.seeds)} at the nominal point and on the plant axis; "
        f"{len(check_seeds)} on the chirp and the arm's paths, which are fixed references whose seeds move the "
        "start). SAC, PID and nMPC all see the same episodes.", "",
        *rl_targets(main_rows, check_rows), "",
    ]
    (args.docs / "results.md").write_text("\n".join(lines))
    (args.docs / "results.json").write_text(json.dumps(
        {"commit": info, "versions": versions(), "wall_s": wall, "sweeps": sweep_data, "dt": dt_data,
         "studies": [dataclasses.asdict(main_study), dataclasses.asdict(dt_study)]}, indent=1, default=float))
    print(f"wrote {args.docs / 'results.md'} and {len(copied)} figures in {figdir} ({wall / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
