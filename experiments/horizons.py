"""Run (or resume) the horizon study and write docs/horizons.md from its saved data.

    python scripts/horizons.py [--workers 1] [--runs runs/horizons] [--docs docs] [--no-run]

Runs studies/horizons.toml (nMPC, SnMPC, PIDnMPC, gnmpc), studies/horizons_rti.toml (rti) and
studies/horizons_nlmpc.toml (nlmpc, Van der Pol) into ``<runs>/<name>``, and the disturbance-estimate
ablation (``<runs>/ablation``: the Van der Pol sine and irregular families at the default horizons with
``disturbance_gain=0``), then writes the page: per plant, agent, horizon and family the mean, median, IQM
and max of the tracking error (nRMSE of the worst output; RMSE on steps, where nRMSE is undefined), the
share of episodes above 3x the group's median, act() p50, the horizons that hold on every family, and
the analysis of the Van der Pol episodes that lose the reference. Everything is read from the run
directories (metrics.csv, episodes/*.npz); nothing is re-run to make the page.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections import defaultdict
from datetime import datetime, UTC
from pathlib import Path

import numpy as np


import agents
from experiments.pages import add_accept_argument, code_note, commit_label, versions_text
from experiments.cli import Execution, run_study
from nmpc_gym.evaluation.executors import make_executor
from nmpc_gym.evaluation.metrics import (
    TAIL_FACTOR,
    TAIL_FLOOR,
    bootstrap_ci,
    episode_metrics,
    in_tail,
    share_above,
)
from nmpc_gym.evaluation.provenance import git_commit
from nmpc_gym.evaluation.report import load_episode, number, read_rows
from nmpc_gym.evaluation.run_directory import RunDirectoryError, check_run_code
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.study import Study
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.scenario import tracking_env
from nmpc_gym.plants.vanderpol import VanDerPolParams
from nmpc_gym.references import FAMILIES

ROOT = Path(__file__).resolve().parents[1]

STUDIES = ("horizons", "horizons_rti", "horizons_nlmpc")
VDP = "nmpc_gym/VanDerPol-v1"
TAIL, FLOOR = TAIL_FACTOR, TAIL_FLOOR  # an episode in its group's tail "loses the reference" here (metrics.in_tail)
QUALITY = 2.0  # a candidate default keeps every family's median within QUALITY x the best over the horizons
MAX_COST = 10.0  # if none does, a horizon that holds only at a larger cost than this in median is no default
ABLATION_AGENTS = ("nmpc", "gnmpc")
ADAPTIVE = "_adaptive"  # the label of PIDnMPC with adaptive=True (its own rows, beside the fixed-model PIDnMPC)
AGENT_ORDER = ("nmpc", "snmpc", "pidnmpc", "pidnmpc" + ADAPTIVE, "gnmpc", "rti", "nlmpc")
ABLATION_FAMILIES = ("sine", "irregular")


def error_column(reference: str) -> str:
    return "rmse_worst" if reference == "step" else "nrmse_worst"


@functools.cache
def nominal_dt() -> float:
    """The studies' control period [s]: the envs' (Van der Pol's, as the pendulum's and the arm's)."""
    return tracking_env(VDP).dt


@functools.cache
def default_s(agent: str, env_id: str) -> float | None:
    """Agent ``agent``'s default prediction horizon [s] on env ``env_id``'s plant (None: it has none;
    ``pidnmpc_adaptive``: PIDnMPC's)."""
    seconds = agents.default_horizon_s(agent.removesuffix(ADAPTIVE), tracking_env(env_id).task.plant)
    return None if seconds is None else round(seconds, 9)


def horizon_of(spec: Variant, env_id: str) -> float | None:
    """The spec's prediction horizon [s] (its option, or the agent's default on the env); None for other
    sweeps."""
    opts = dict(spec.options)
    if set(opts) - {"horizon", "disturbance_gain", "adaptive"}:
        return None
    return round(opts["horizon"] * nominal_dt(), 9) if "horizon" in opts else default_s(spec.agent, env_id)


def collect(rows: list[dict[str, str]]) -> dict[tuple[str, str, float, str], list[dict[str, str]]]:
    """{(env, agent, horizon [s], family): rows} of the study's episodes (failed ones included)."""
    out: dict[tuple[str, str, float, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        spec = Variant.from_json(r["spec"])
        if dict(spec.options).get("disturbance_gain") is not None:
            continue
        h = horizon_of(spec, r["env"])
        if h is not None:
            label = spec.agent + (ADAPTIVE if dict(spec.options).get("adaptive") else "")
            out[(r["env"], label, h, r["reference"])].append(r)
    return out


def group_stats(rs: list[dict[str, str]], reference: str) -> dict[str, float]:
    ok = [r for r in rs if not r["failed"]]
    vals = np.array([number(r[error_column(reference)]) for r in ok])
    finite = vals[np.isfinite(vals)]
    mean, mlo, mhi = bootstrap_ci(vals)
    med, dlo, dhi = bootstrap_ci(vals, statistic="median")
    q, qlo, qhi = bootstrap_ci(vals, statistic="iqm")
    return {
        "n": len(rs),
        "failed": len(rs) - len(ok),
        "diverged": sum(r["diverged"] == "True" for r in ok),
        "non_finite": int(vals.size - finite.size),
        "mean": mean,
        "mean_lo": mlo,
        "mean_hi": mhi,
        "median": med,
        "median_lo": dlo,
        "median_hi": dhi,
        "iqm": q,
        "iqm_lo": qlo,
        "iqm_hi": qhi,
        "max": float(finite.max()) if finite.size else math.nan,
        "n_above": int(in_tail(finite).sum()),
        "n_above_literal": int((finite > TAIL * np.median(finite)).sum()) if finite.size else 0,
        "share_above": share_above(vals, TAIL),
        "ct_p50_ms": float(np.median([number(r["ct_p50_ms"]) for r in ok])) if ok else math.nan,
        "ct_p95_ms": float(np.median([number(r["ct_p95_ms"]) for r in ok])) if ok else math.nan,
    }


def f3(v: float) -> str:
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.3f}" if 1e-3 <= abs(v) < 100 else f"{v:.2e}"


def literal(s: dict[str, float]) -> str:
    return f" ({s['n_above_literal']})" if s["n_above_literal"] != s["n_above"] else ""


def holds(stats: dict[str, dict[str, float]]) -> bool:
    """No episode above TAIL x its family's median (and FLOOR) on any family, every episode finished and
    finite."""
    return all(s["n_above"] == 0 and s["failed"] == 0 and s["non_finite"] == 0 for s in stats.values()) and len(
        stats
    ) == len(FAMILIES)


def run_adaptive(run: Path, workers: int, accept_changed_code: bool = False) -> list[dict[str, str]]:
    """PIDnMPC with re-simulated closed-loop responses (``adaptive=True``) on Van der Pol at the study's
    horizons, every seeded family, 10 seeds (the preview lengthened as the study does)."""
    values = Study.from_toml(ROOT / "studies" / "horizons.toml").sweeps[0].values
    preview = tracking_env(VDP).task.preview
    specs = []
    for h in values:
        n = agents.horizon_at("pidnmpc", h, nominal_dt())["horizon"]
        specs.append(
            Variant("pidnmpc", options=(("adaptive", True), ("horizon", n)), preview=n if n > preview else None)
        )
    config = EvalConfig(envs=(VDP,), references=FAMILIES, seeds=tuple(range(10)), variants=tuple(specs))
    executor = make_executor("local", workers)
    return evaluate(config, run, agents.make, executor=executor, accept_changed_code=accept_changed_code)


def run_ablation(run: Path, workers: int, accept_changed_code: bool = False) -> list[dict[str, str]]:
    """Van der Pol sine and irregular at the default horizons, with and without the disturbance estimate."""
    specs = tuple(Variant(a, options=(("disturbance_gain", 0.0),)) for a in ABLATION_AGENTS)
    config = EvalConfig(envs=(VDP,), references=ABLATION_FAMILIES, seeds=tuple(range(10)), variants=specs)
    executor = make_executor("local", workers)
    return evaluate(config, run, agents.make, executor=executor, accept_changed_code=accept_changed_code)


def dominant_frequency(t: np.ndarray, y: np.ndarray, t0: float = 2.0) -> float:
    """Frequency [Hz] of the largest peak of y's spectrum after t0 (the mean removed)."""
    sel = t >= t0
    yy = y[sel] - y[sel].mean()
    if yy.size < 8:
        return math.nan
    n = 8 * yy.size  # zero-padded for resolution
    spec = np.abs(np.fft.rfft(yy * np.hanning(yy.size), n))
    freqs = np.fft.rfftfreq(n, t[1] - t[0])
    return float(freqs[1:][np.argmax(spec[1:])])


def episode_features(run: Path, r: dict[str, str]) -> dict[str, float]:
    """What a Van der Pol episode's loss of the reference could have in common: saturation, the jump at
    the start, the reference's frequency and the output's (the limit cycle?), the energy of the output."""
    ep = load_episode(run / "episodes", r)
    t, y, ref, u = ep.times, ep.outputs[:, 0], ep.references[:, 0], ep.actions[:, 0]
    late = t[:-1] >= 2.0
    v = ep.states[:, 1]
    return {
        "sat": number(r["saturation_0"]),
        "sat_late": float(np.mean(np.abs(u[late]) >= VanDerPolParams().u_limit - 1e-9)),
        "jump": float(abs(ref[0] - y[0])),
        "f_ref": dominant_frequency(t, ref),
        "f_y": dominant_frequency(t, y),
        "amp_y": float(np.ptp(y[t >= 2.0]) / 2),
        "amp_r": float(np.ptp(ref[t >= 2.0]) / 2),
        "v_y": float(np.abs(v[t >= 2.0]).max()),
        "v_r": float(np.abs(np.gradient(ref, t)[t >= 2.0]).max()),
        "err": number(r["nrmse_worst"]),
        "err_2s": episode_metrics(ep, step=False, transient=2.0)["nrmse_worst"],
    }


def matched_start(runs: Path) -> dict:
    """The Van der Pol sine family at the default horizons, each seed's reference (read from the study's
    nominal episode) started on the reference, x0 = (r(0), r'(0)), instead of the seeded start: is the loss
    of the reference entered from the initial transient? Saved to ``<runs>/matched.json`` for the page."""
    import gymnasium as gym

    from nmpc_gym.evaluation.episode import rollout

    out: dict = {}
    rows = collect(read_rows(runs / "horizons"))
    for agent in ABLATION_AGENTS:
        by_seed = {r["seed"]: r for r in rows[(VDP, agent, default_s(agent, VDP), "sine")]}
        for seed in range(10):
            saved = load_episode(runs / "horizons" / "episodes", by_seed[str(seed)])
            ref = saved.references.copy()  # r(t) at every sample of the seeded episode
            dt = saved.dt
            env = gym.make(VDP, reference=ref)
            x0 = [float(ref[0, 0]), float((ref[1, 0] - ref[0, 0]) / dt)]
            ep = rollout(env, agents.make(agent, env), seed, options={"initial_state": x0})
            m = episode_metrics(ep, step=False)
            out[f"{agent}|{seed}"] = {"nrmse_worst": m["nrmse_worst"], "saturation_0": m["saturation_0"]}
    (runs / "matched.json").write_text(json.dumps(out, indent=1))
    return out


TABLE_START = "<!-- default horizons: generated from Plant.horizons by `python scripts/horizons.py --agents-table` -->"
TABLE_END = "<!-- end of the default horizons -->"


def defaults_table() -> list[str]:
    """The default prediction horizon of every agent that has one, per plant (``agents.default_horizon_s``:
    the plant's ``horizons``, else the config's fallback), as the agents page shows it."""
    import nmpc_gym

    plants = [(e.split("/")[-1], tracking_env(e).task.plant) for e in nmpc_gym.ENV_IDS]
    lines = [
        "| agent | " + " | ".join(name for name, _ in plants) + " | own plant (fallback) |",
        "|---" * (len(plants) + 2) + "|",
    ]
    for agent in agents.horizon_agents():
        cells = []
        for _, plant in plants:
            seconds = agents.default_horizon_s(agent, plant)
            cells.append(f"{seconds:g} s" + ("" if agent in plant.horizons else " (fallback)"))
        fallback = agents.default_horizon_s(agent)
        lines.append(f"| `{agent}` | " + " | ".join(cells) + f" | {fallback:g} s |")
    return lines


def agents_page(text: str) -> str:
    """The agents page ``text`` with its default-horizons table regenerated."""
    i, j = text.index(TABLE_START), text.index(TABLE_END)
    return text[: i + len(TABLE_START)] + "\n" + "\n".join(defaults_table()) + "\n" + text[j:]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "horizons")
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    p.add_argument("--no-run", action="store_true", help="only write the page from the run directories")
    p.add_argument(
        "--agents-table", action="store_true", help="only regenerate the default-horizons table of docs/agents.md"
    )
    p.add_argument(
        "--only",
        nargs="+",
        default=None,
        help=f"parts to run (default all: ablation {' '.join(STUDIES)} adaptive matched)",
    )
    add_accept_argument(p)
    args = p.parse_args(argv)
    agents_md = args.docs / "agents.md"
    if agents_md.is_file():  # the agents page's table follows the plant records
        agents_md.write_text(agents_page(agents_md.read_text()))
    if args.agents_table:
        print(f"wrote the default horizons of {agents_md}")
        return 0
    info = git_commit()
    args.runs.mkdir(parents=True, exist_ok=True)
    walls = json.loads((args.runs / "walls.json").read_text()) if (args.runs / "walls.json").is_file() else {}
    if not args.no_run:
        for name in args.only or ("ablation", *STUDIES, "adaptive", "matched"):
            t0 = time.perf_counter()
            if name == "ablation":
                run_ablation(args.runs / "ablation", args.workers, args.accept_changed_code)
            elif name == "adaptive":
                run_adaptive(args.runs / "adaptive", args.workers, args.accept_changed_code)
            elif name == "matched":
                matched_start(args.runs)
            else:
                study = Study.from_toml(ROOT / "studies" / f"{name}.toml")
                execution = Execution(
                    args.runs / name,
                    workers=args.workers,
                    no_figures=True,
                    accept_changed_code=args.accept_changed_code,
                )
                code = run_study(study, execution)
                if code != 0:
                    return code
            walls[name] = walls.get(name, 0.0) + time.perf_counter() - t0  # a resumed run adds its part
            walls["workers"] = args.workers
            (args.runs / "walls.json").write_text(json.dumps(walls, indent=1))
    try:  # the stored runs the page reads: made by this code, or accepted
        for run in sorted({p.parent for p in args.runs.rglob("run.json")}):
            check_run_code(run, args.accept_changed_code)
    except RunDirectoryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    page, data = write_page(args.runs, info, walls, args.docs)
    (args.docs / "horizons.md").write_text(page)
    (args.docs / "horizons.json").write_text(json.dumps(data, indent=1, default=float))
    print(f"wrote {args.docs / 'horizons.md'}")
    return 0


def write_page(runs: Path, info: dict, walls: dict[str, float], docs: Path) -> tuple[str, dict]:
    """The page's text and its data (docs/horizons.json): the head, the recommendation table, per plant and agent
    the table over horizons and families with the choice, the figure and the Van der Pol section."""
    groups, run_of, present = _read_groups(runs)
    stats = {k: group_stats(rs, k[3]) for k, rs in groups.items()}
    envs = list(dict.fromkeys(k[0] for k in stats))
    agent_names = [a for a in AGENT_ORDER if any(k[1] == a for k in stats)]
    n_eps = sum(len(rs) for rs in groups.values())
    lines = _page_head(info, walls, runs, present, n_eps)
    data: dict = {"commit": info, "groups": {f"{k[0]}|{k[1]}|{k[2]}|{k[3]}": v for k, v in stats.items()}}
    recs: dict[str, dict[str, dict]] = defaultdict(dict)
    for env in envs:
        lines += [f"## {env.split('/')[-1]}", ""]
        for agent in agent_names:
            hs = sorted({k[2] for k in stats if k[0] == env and k[1] == agent})
            if hs:
                section, recs[env][agent] = _agent_section(env, agent, hs, stats)
                lines += section
    data["recommendation_inputs"] = recs
    lines[lines.index("## " + envs[0].split("/")[-1]) : lines.index("## " + envs[0].split("/")[-1])] = (
        recommendation_table(recs, stats, envs)
    )
    fig = figure(stats, envs, agent_names, runs / "horizons.png")
    if fig is not None:
        (docs / "horizons").mkdir(parents=True, exist_ok=True)
        (docs / "horizons" / "horizons.png").write_bytes(fig.read_bytes())
        lines[lines.index("## " + envs[0].split("/")[-1]) : lines.index("## " + envs[0].split("/")[-1])] = [
            "![error and act() time against the horizon](horizons/horizons.png)",
            "",
        ]
    lines += trapped_section(groups, run_of, runs, stats)
    return "\n".join(lines) + "\n", data


def _read_groups(runs: Path) -> tuple[dict, dict[tuple[str, str], Path], list[str]]:
    """The episodes of the run directories under ``runs`` (the studies and "adaptive"): {(env, agent, horizon,
    family): rows}, the run of each (env, agent), and the studies present."""
    groups: dict[tuple[str, str, float, str], list[dict[str, str]]] = {}
    run_of: dict[tuple[str, str], Path] = {}
    present = []
    for name in (*STUDIES, "adaptive"):
        run = runs / name
        if not (run / "metrics.csv").is_file():
            continue
        if name in STUDIES:
            present.append(name)
        rows = read_rows(run)
        for key, rs in collect(rows).items():
            groups.setdefault(key, []).extend(rs)
            run_of[(key[0], key[1])] = run
    return groups, run_of, present


def _page_head(info: dict, walls: dict[str, float], runs: Path, present: list[str], n_eps: int) -> list[str]:
    """The page's title and its provenance and method paragraphs."""
    commit = commit_label(info)
    return [
        "# Prediction horizons: tracking and compute against the horizon in seconds",
        "",
        f"Generated by `python scripts/horizons.py` on {datetime.now(UTC).date()} from commit `{commit}`, "
        f"from the run directories of {', '.join(f'`studies/{n}.toml`' for n in present)} "
        f"({n_eps} episodes; wall time of the runs, {walls.get('workers', 1):g} worker(s): "
        + ", ".join(f"{k} {v / 60:.1f} min" for k, v in walls.items() if k != "workers")
        + "); versions: "
        + versions_text()
        + "."
        + (f" {note}" if (note := code_note(runs)) else ""),
        "",
        "Every plant, every seeded family (a seed draws the reference), 10 seeds per point; the horizon is "
        f"the agent's prediction horizon in seconds at dt = {nominal_dt():g} s (`agents.horizon_at`: nMPC's and "
        "PIDnMPC's N, "
        "SnMPC's Nu, the full NMPCs' N), everything else at its default. Error: nRMSE of the worst output after "
        "0.5 s (RMSE [output units] on steps, where the reference is constant after the transient and nRMSE is "
        f"undefined). **tail**: episodes above {TAIL:g}x their group's median and above {FLOOR:g} (the group: plant, "
        "agent, horizon, family; in brackets the count without the floor, where it differs: at medians of 1e-4 "
        f"{TAIL:g}x the median is no lost reference). "
        "act(): the median over episodes of each episode's p50, measured in this run (each worker beside "
        "another job on the second core). A horizon **holds** on a plant when no family has a tail episode.",
        "",
    ]


def _agent_section(env: str, agent: str, hs: list[float], stats: dict) -> tuple[list[str], dict]:
    """One agent's section on one plant: its table over the horizons ``hs`` and families, where it holds and
    the chosen horizon; and its entry of the recommendation inputs."""
    default = default_s(agent, env)
    lines = [
        f"### {agent} (default {default:g} s)",
        "",
        "| horizon [s] | family | mean [95 % CI] | median [95 % CI] | IQM [95 % CI] | max | tail | act() p50 [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    summary = []
    for h in hs:
        fam = {f: stats[(env, agent, h, f)] for f in FAMILIES if (env, agent, h, f) in stats}
        for f, s in fam.items():
            bad = f" ({s['failed']} failed)" if s["failed"] else ""
            lines.append(
                f"| {h:g}{' (default)' if h == default else ''} | {f} | {f3(s['mean'])} "
                f"[{f3(s['mean_lo'])}, {f3(s['mean_hi'])}] | {f3(s['median'])} [{f3(s['median_lo'])}, "
                f"{f3(s['median_hi'])}] | {f3(s['iqm'])} [{f3(s['iqm_lo'])}, {f3(s['iqm_hi'])}] | "
                f"{f3(s['max'])} | {s['n_above']}/{s['n'] - s['failed']}{literal(s)}{bad} | "
                f"{s['ct_p50_ms']:.4f} |"
            )
        ct = float(np.median([s["ct_p50_ms"] for s in fam.values()]))
        summary.append((h, holds(fam), sum(s["n_above"] for s in fam.values()), ct, fam))
    lines.append("")
    good, choice = choose(summary, tracking_env(env).task.preview * nominal_dt())
    lines.append(
        "Holds (no tail episode on any family) at: "
        + (", ".join(f"{h:g} s" for h, ok, *_ in summary if ok) or "**no horizon**")
        + f"; of those, with every family's median within {QUALITY:g}x its lowest over the horizons: "
        + (", ".join(f"{x[0]:g} s" for x in good) or "**none**")
        + ". Tail episodes per horizon: "
        + ", ".join(f"{h:g} s: {n}" for h, _, n, *_ in summary)
        + "."
    )
    if choice:
        ct_default = next((x[3] for x in summary if x[0] == default), math.nan)
        costs = median_costs(summary, choice)
        lines.append(
            f"Chosen: **{choice[0]:g} s** (act() p50 {choice[3]:.4f} ms; the default's "
            f"{ct_default:.4f} ms)"
            + (
                "."
                if not costs
                else ", no horizon holds without it: **at a "
                "cost in median**: " + ", ".join(f"{f} {v:.1f}x its lowest" for f, v in costs.items()) + "."
            )
        )
    lines.append("")
    rec = {
        "default_s": default,
        "config_s": round(agents.default_horizon(agent.removesuffix(ADAPTIVE)) * agents.FALLBACK_DT, 9),
        "holds_at": [h for h, ok, *_ in summary if ok],
        "holds_with_quality": [x[0] for x in good],
        "recommended_s": choice[0] if choice else None,
        "median_costs": median_costs(summary, choice) if choice else {},
        "tails": {str(h): n for h, _, n, *_ in summary},
        "act_p50_ms": {str(x[0]): x[3] for x in summary},
    }
    return lines, rec


def median_costs(summary: list[tuple], x: tuple) -> dict[str, float]:
    """The families on which candidate ``x``'s median is above QUALITY x the lowest over the horizons:
    {family: ratio}."""
    best = {f: min(y[4][f]["median"] for y in summary if f in y[4]) for f in FAMILIES}
    return {f: s["median"] / best[f] for f, s in x[4].items() if s["median"] > QUALITY * best[f]}


def choose(summary: list[tuple], longest: float) -> tuple[list[tuple], tuple | None]:
    """(candidates, choice) from [(horizon, holds, n_tail, act p50, {family: stats})].

    A default must fit the env's observation: horizons above ``longest`` (the env's preview [s]) are no
    candidates (the study lengthens the preview to measure them). The candidates hold (no tail episode on
    any family) and keep every family's median within QUALITY x its lowest over the horizons; the choice is
    the shortest candidate (act() time grows with the horizon). If no horizon that holds keeps the medians,
    the choice is the one that holds with the smallest largest ratio of its family medians to their lowest
    (the shortest of equals; its cost is shown with it, ``median_costs``), if that ratio is at most
    MAX_COST; None otherwise."""
    holding = [x for x in summary if x[1] and x[0] <= longest + 1e-9]
    good = [x for x in holding if not median_costs(summary, x)]
    if good:
        return good, min(good, key=lambda x: x[0])
    best = {f: min(y[4][f]["median"] for y in summary if f in y[4]) for f in FAMILIES}

    def worst_ratio(x: tuple) -> float:
        return max(s["median"] / best[f] if best[f] > 0 else math.inf for f, s in x[4].items())

    pool = [x for x in holding if worst_ratio(x) <= MAX_COST]
    return good, (min(pool, key=lambda x: (worst_ratio(x), x[0])) if pool else None)


def recommendation_table(recs, stats, envs) -> list[str]:
    """The chosen horizon per plant and agent with its evidence, against the config's own horizon (the default
    before per-plant horizons) and the plant's default (``Plant.horizons``)."""
    lines = [
        "## Recommended horizons",
        "",
        f"Rule: the shortest horizon (act() time grows with it) at which no family has an episode above {TAIL:g}x "
        f"its median and {FLOOR:g}, and every family's median is within {QUALITY:g}x its lowest over the swept "
        "horizons; if no "
        f"horizon that holds keeps the medians, the one that holds with the smallest cost in median (stated), if "
        f"that cost is at most {MAX_COST:g}x; a horizon longer than the env's preview is measured (the preview "
        "lengthened) but is no default, since the env's observation would not cover it (without "
        "the median condition a horizon at which an agent tracks uniformly badly would pass: nMPC and SnMPC "
        "get worse with every step past their default on the pendulum and show no tail there). Per family: "
        "mean / median / max of the error at the config's horizon → at the recommended one; act() p50: the median "
        "over the families, both measured in this run. The plant's default is what `agents.make` applies "
        "(`Plant.horizons`; [agents](agents.md#default-prediction-horizons)).",
        "",
        "| plant | agent | config's [s] | recommended [s] | plant's default [s] | "
        + " | ".join(FAMILIES)
        + " | act() p50 [ms] config's → recommended |",
        "|---" * (6 + len(FAMILIES)) + "|",
    ]
    for env in envs:
        for agent, rec in recs[env].items():
            h, before = rec["recommended_s"], rec["config_s"]
            cells = []
            for f in FAMILIES:
                d = stats.get((env, agent, before, f))
                c = stats.get((env, agent, h, f)) if h is not None else None
                fmt = lambda s: f"{f3(s['mean'])} / {f3(s['median'])} / {f3(s['max'])}" if s else "—"  # noqa: E731
                cells.append(fmt(d) if h is None or h == before else f"{fmt(d)} → {fmt(c)}")
            ct = rec["act_p50_ms"]
            ct_text = f"{ct.get(str(before), math.nan):.4f}" + (
                f" → {ct[str(h)]:.4f}" if h is not None and h != before else ""
            )
            cost = "".join(f" ({f} median {v:.1f}x)" for f, v in rec["median_costs"].items())
            chosen = "**none holds**" if h is None else f"{h:g}{cost}"
            lines.append(
                f"| {env.split('/')[-1]} | {agent} | {before:g} | {chosen} | {rec['default_s']:g} | "
                + " | ".join(cells)
                + f" | {ct_text} |"
            )
    lines.append("")
    for env in envs:  # the agents no horizon holds for, in words: a measured limit of the scheme on the plant
        for agent, rec in recs[env].items():
            if rec["recommended_s"] is not None:
                continue
            holding = ", ".join(f"{h:g} s" for h in rec["holds_at"]) or "no horizon"
            lost = ", ".join(f"{h} s: {n}" for h, n in rec["tails"].items())
            lines.append(
                f"- **{agent} on {env.split('/')[-1]}: no horizon holds**, the scheme's measured limit on this plant. "
                f"No episode is lost at {holding} only, each either beyond the env's preview or at a median more "
                f"than {MAX_COST:g}x its best; lost episodes (of 40) per horizon: {lost}. It "
                f"keeps the default {rec['default_s']:g} s."
            )
    return lines + [""]


def pooled_summary(feats) -> list[str]:
    """Trapped against tracking Van der Pol sine episodes, pooled over the MPCs (PIDnMPC, which fails on
    its fixed linear model, left out) at horizons <= 0.3 s and at >= 0.5 s."""
    lines = []
    for label, sel in (
        ("0.2 and 0.3 s (the defaults)", lambda h: 0.2 - 1e-9 <= h <= 0.3 + 1e-9),
        (">= 0.5 s", lambda h: h >= 0.5 - 1e-9),
    ):
        kinds: dict[bool, list[dict[str, float]]] = {True: [], False: []}
        for (agent, h, fam), items in feats.items():
            if fam == "sine" and agent != "pidnmpc" and sel(h):
                for trapped, f, _ in items:
                    kinds[trapped].append(f)
        n_t, n_ok = len(kinds[True]), len(kinds[False])
        if not n_t + n_ok:
            continue
        lines.append(
            f"- Sine family, every MPC but PIDnMPC, horizons {label}: {n_t} of {n_t + n_ok} episodes in the tail."
        )
        for kind, fs in ((True, kinds[True]), (False, kinds[False])):
            if not fs:
                continue
            m = {k: float(np.mean([f[k] for f in fs])) for k in fs[0]}
            held = float(np.mean([f["sat_late"] > 0.9 for f in fs]))
            lines.append(
                f"  {'tail' if kind else 'the rest'}: input at the limit {m['sat']:.2f} of the episode and "
                f"{m['sat_late']:.2f} after 2 s ({100 * held:.0f} % of them > 0.9 after 2 s);"
                f" output amplitude {m['amp_y']:.2f} against the reference's {m['amp_r']:.2f}, peak "
                f"velocity {m['v_y']:.2f} against {m['v_r']:.2f}; frequency {m['f_y']:.2f} Hz against the "
                "reference's "
                f"{m['f_ref']:.2f} Hz; initial jump |r(0) - y(0)| {m['jump']:.2f}; nRMSE after 2 s "
                f"{m['err_2s']:.3f}."
            )
    return lines + [""] if lines else []


def trapped_section(groups, run_of, runs: Path, stats) -> list[str]:
    """The Van der Pol episodes that lose the reference, against those that do not."""
    lines = [
        "## Van der Pol: the episodes that lose the reference",
        "",
        "A tail episode that is still at the input limit after 2 s, with the output oscillating far beyond the "
        "reference, has lost it for good (trapped); one that is back on the reference after 2 s was a slow, "
        "input-limited start. The numbers:",
        "",
    ]
    feats = _tail_features(groups, run_of, stats)
    lines += pooled_summary(feats)
    lines += _features_table(feats)
    lines += _late_tail_table(feats)
    lines += _tail_seeds(feats)
    lines += _ablation_table(runs, groups)
    lines += _matched_table(runs, groups)
    return lines


def _tail_features(groups: dict, run_of: dict, stats: dict) -> dict:
    """{(agent, horizon, family): [(in the tail, episode features, row)]} of the Van der Pol episodes that finished
    (the step family left out)."""
    feats: dict[tuple[str, float, str], list[tuple[bool, dict[str, float], dict[str, str]]]] = defaultdict(list)
    for (env, agent, h, fam), rs in groups.items():
        if env != VDP or fam == "step":
            continue
        med = stats[(env, agent, h, fam)]["median"]
        for r in rs:
            if r["failed"]:
                continue
            f = episode_features(run_of[(env, agent)], r)
            feats[(agent, h, fam)].append((f["err"] > max(TAIL * med, FLOOR), f, r))
    return feats


def _features_table(feats: dict) -> list[str]:
    """The means of the episode features of the tail and the rest, per agent at its default horizon and at 1 s,
    sine and irregular families."""
    lines = [
        "Per agent at its default horizon and at 1 s, sine and irregular families: tail = above "
        f"{TAIL:g}x the group's median and above {FLOOR:g}. sat: share of the whole episode with |u| at the "
        f"limit ({VanDerPolParams().u_limit:g}); sat after 2 s; jump: |r(0) - y(0)|; f_ref, f_y: dominant "
        "frequency of the reference and "
        "of the output after 2 s [Hz]; amp: half the peak-to-peak of y and r after 2 s; peak |velocity| of y "
        "and r after 2 s. Means over the episodes of each kind.",
        "",
        "| agent | horizon [s] | family | kind | n | nRMSE | sat | sat after 2 s | jump | f_ref | f_y | "
        "amp y / r | peak velocity y / r |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (agent, h, fam), items in sorted(feats.items()):
        default = default_s(agent, VDP)
        if h not in (default, 1.0) or fam not in ("sine", "irregular"):
            continue
        for kind in (True, False):
            sel = [f for t, f, _ in items if t == kind]
            if not sel:
                continue
            m = {k: float(np.mean([f[k] for f in sel])) for k in sel[0]}
            kind_name = "tail" if kind else "rest"
            lines.append(
                f"| {agent} | {h:g} | {fam} | {kind_name} | {len(sel)} | {f3(m['err'])} | {m['sat']:.2f} | "
                f"{m['sat_late']:.2f} | {m['jump']:.2f} | {m['f_ref']:.2f} | {m['f_y']:.2f} | "
                f"{m['amp_y']:.2f} / {m['amp_r']:.2f} | {m['v_y']:.2f} / {m['v_r']:.2f} |"
            )
    lines.append("")
    return lines


def _late_tail_table(feats: dict) -> list[str]:
    """The tail counts and medians with the error measured after 0.5 s and after 2 s, per agent and horizon: the
    transient or a lost reference?"""
    lines = [
        f"Tail episodes (above {TAIL:g}x the group's median and {FLOOR:g}) with the error measured after 0.5 s "
        "(the study's "
        "metric) and after 2 s, per agent and horizon (sine / irregular / random); an episode that has lost "
        "the reference stays in the tail after 2 s, a slow initial transient leaves it:",
        "",
        "| agent | horizon [s] | tail after 0.5 s | tail after 2 s | median after 0.5 s | median after 2 s | "
        "max after 2 s |",
        "|---|---|---|---|---|---|---|",
    ]
    for agent in dict.fromkeys(k[0] for k in feats):
        for h in sorted({k[1] for k in feats if k[0] == agent}):
            t05, t2, m05, m2, x2 = [], [], [], [], []
            for fam in ("sine", "irregular", "random"):
                items = feats.get((agent, h, fam), [])
                if not items:
                    t05.append("—"), t2.append("—"), m05.append("—"), m2.append("—"), x2.append("—")
                    continue
                e05 = np.array([f["err"] for _, f, _ in items])
                e2 = np.array([f["err_2s"] for _, f, _ in items])
                t05.append(str(int((e05 > max(TAIL * np.median(e05), FLOOR)).sum())))
                t2.append(str(int((e2 > max(TAIL * np.median(e2), FLOOR)).sum())))
                m05.append(f3(float(np.median(e05))))
                m2.append(f3(float(np.median(e2))))
                x2.append(f3(float(e2.max())))
            lines.append(
                f"| {agent} | {h:g} | {' / '.join(t05)} | {' / '.join(t2)} | {' / '.join(m05)} | "
                f"{' / '.join(m2)} | {' / '.join(x2)} |"
            )
    lines.append("")
    return lines


def _tail_seeds(feats: dict) -> list[str]:
    """Which seeds are in the tail, per agent at its default horizon (do they share the reference?)."""
    lines = ["Tail seeds at the default horizon (sine, irregular):", ""]
    for (agent, h, fam), items in sorted(feats.items()):
        if h != default_s(agent, VDP) or fam not in ("sine", "irregular"):
            continue
        seeds = [r["seed"] for t, _, r in items if t]
        lines.append(f"- {agent} {fam}: seeds {', '.join(seeds) if seeds else 'none'}")
    lines.append("")
    return lines


def _ablation_table(runs: Path, groups: dict) -> list[str]:
    """The disturbance estimate off against on at the default horizon (the ablation run under ``runs``, if any)."""
    abl = runs / "ablation"
    if not (abl / "metrics.csv").is_file():
        return []
    rows = read_rows(abl)
    lines = [
        "Disturbance estimate off (`disturbance_gain=0`) at the default horizon, against on "
        "(the study's nominal point), 10 seeds:",
        "",
        "| agent | family | gain | mean | median | max | tail |",
        "|---|---|---|---|---|---|---|",
    ]
    for agent in ABLATION_AGENTS:
        for fam in ABLATION_FAMILIES:
            on = groups.get((VDP, agent, default_s(agent, VDP), fam), [])
            off = [r for r in rows if Variant.from_json(r["spec"]).agent == agent and r["reference"] == fam]
            for gain, rs in (("0.5 (default)", on), ("0", off)):
                if not rs:
                    continue
                s = group_stats(rs, fam)
                lines.append(
                    f"| {agent} | {fam} | {gain} | {f3(s['mean'])} | {f3(s['median'])} | {f3(s['max'])} | "
                    f"{s['n_above']}/{s['n'] - s['failed']}{literal(s)} |"
                )
            by_seed = {r["seed"]: number(r["nrmse_worst"]) for r in on}
            diffs = [abs(number(r["nrmse_worst"]) - by_seed[r["seed"]]) for r in off if r["seed"] in by_seed]
            if diffs:
                lines.append(f"| {agent} | {fam} | largest change of one seed's nRMSE | {max(diffs):.2e} | | | |")
    lines.append("")
    return lines


def _matched_table(runs: Path, groups: dict) -> list[str]:
    """Seeded starts against starts on the reference (``matched_start``'s file under ``runs``, if any)."""
    matched = runs / "matched.json"
    if not matched.is_file():
        return []
    m = json.loads(matched.read_text())
    lines = [
        "Started on the reference (x0 = (r(0), r'(0)), the same reference samples as the seed's episode) "
        "instead of the seeded start, default horizons, sine family:",
        "",
        "| agent | seed | nRMSE seeded start | nRMSE started on the reference | saturation seeded / on the reference |",
        "|---|---|---|---|---|",
    ]
    for agent in ABLATION_AGENTS:
        h = default_s(agent, VDP)
        seeded = {r["seed"]: r for r in groups.get((VDP, agent, h, "sine"), [])}
        for seed in range(10):
            k = f"{agent}|{seed}"
            if k not in m or str(seed) not in seeded:
                continue
            r = seeded[str(seed)]
            lines.append(
                f"| {agent} | {seed} | {f3(number(r['nrmse_worst']))} | {f3(m[k]['nrmse_worst'])} | "
                f"{number(r['saturation_0']):.2f} / {m[k]['saturation_0']:.2f} |"
            )
        seeded_vals = np.array([number(r["nrmse_worst"]) for r in seeded.values()])
        matched_vals = np.array([m[f"{agent}|{sd}"]["nrmse_worst"] for sd in range(10) if f"{agent}|{sd}" in m])
        if seeded_vals.size and matched_vals.size:
            limit = max(TAIL * float(np.median(seeded_vals)), FLOOR)
            lines.append(
                f"| {agent} | above {limit:.3f} ({TAIL:g}x the seeded median, or {FLOOR:g}) | "
                f"{int((seeded_vals > limit).sum())} of {seeded_vals.size} | "
                f"{int((matched_vals > limit).sum())} of {matched_vals.size} | |"
            )
    lines.append("")
    return lines


def figure(stats, envs, agent_names, path: Path) -> Path | None:
    """Per plant: median (solid) and mean (dashed) error against the horizon per agent and family, and
    act() p50 against the horizon."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(
        len(envs), len(FAMILIES) + 1, figsize=(3.2 * (len(FAMILIES) + 1), 2.8 * len(envs)), squeeze=False
    )
    colors = dict(zip(agent_names, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for i, env in enumerate(envs):
        for j, fam in enumerate((*FAMILIES, "act")):
            ax = axes[i][j]
            for agent in agent_names:
                hs = sorted({k[2] for k in stats if k[0] == env and k[1] == agent and k[3] == "sine"})
                if not hs:
                    continue
                if fam == "act":
                    ct = [
                        np.median(
                            [stats[(env, agent, h, f)]["ct_p50_ms"] for f in FAMILIES if (env, agent, h, f) in stats]
                        )
                        for h in hs
                    ]
                    ax.plot(hs, ct, "o-", ms=3, color=colors[agent], label=agent)
                    continue
                hs = [h for h in hs if (env, agent, h, fam) in stats]
                ax.plot(
                    hs,
                    [stats[(env, agent, h, fam)]["median"] for h in hs],
                    "o-",
                    ms=3,
                    color=colors[agent],
                    label=agent,
                )
                ax.plot(hs, [stats[(env, agent, h, fam)]["mean"] for h in hs], "--", lw=1, color=colors[agent])
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{env.split('/')[-1]} {fam}", fontsize=8)
            if i == len(envs) - 1:
                ax.set_xlabel("horizon [s]")
            ax.set_ylabel("act() p50 [ms]" if fam == "act" else ("RMSE" if fam == "step" else "nRMSE"), fontsize=8)
    handles = {}
    for ax in axes[:, -1]:
        for hd, lb in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lb, hd)
    axes[0][-1].legend(list(handles.values()), list(handles), fontsize=7)
    fig.suptitle("Error against the prediction horizon: median (solid) and mean (dashed) over 10 seeds", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    raise SystemExit(main())
