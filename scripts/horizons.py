"""Run (or resume) the horizon study and write docs/horizons.md from its saved data (issue 19).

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
import json
import math
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
from agents.cli import sweep_main  # noqa: E402
from nmpc_gym.evaluation.executors import make_executor  # noqa: E402
from nmpc_gym.evaluation.metrics import bootstrap_ci, iqm, share_above  # noqa: E402
from nmpc_gym.evaluation.provenance import git_commit, versions  # noqa: E402
from nmpc_gym.evaluation.report import load_episode, number, read_rows  # noqa: E402
from nmpc_gym.evaluation.runner import AgentSpec, EvalConfig, evaluate, spec_from_json  # noqa: E402
from nmpc_gym.evaluation.study import Study  # noqa: E402

STUDIES = ("horizons", "horizons_rti", "horizons_nlmpc")
FAMILIES = ("step", "sine", "irregular", "random")
VDP = "nmpc_gym/VanDerPol-v0"
DT = 0.01
TAIL = 3.0  # an episode "loses the reference" when its error is above TAIL x its group's median
ABLATION_AGENTS = ("nmpc", "gnmpc")
ABLATION_FAMILIES = ("sine", "irregular")


def error_column(reference: str) -> str:
    return "rmse_worst" if reference == "step" else "nrmse_worst"


def horizon_of(spec: AgentSpec) -> float | None:
    """The spec's prediction horizon [s] (its option, or the agent's default); None for other sweeps."""
    opts = dict(spec.options)
    if set(opts) - {"horizon", "disturbance_gain"}:
        return None
    n = opts.get("horizon", agents.default_horizon(spec.agent))
    return None if n is None else round(n * DT, 9)


def collect(rows: list[dict[str, str]]) -> dict[tuple[str, str, float, str], list[dict[str, str]]]:
    """{(env, agent, horizon [s], family): rows} of the study's episodes (failed ones included)."""
    out: dict[tuple[str, str, float, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        spec = spec_from_json(r["spec"])
        if dict(spec.options).get("disturbance_gain") is not None:
            continue
        h = horizon_of(spec)
        if h is not None:
            out[(r["env"], spec.agent, h, r["reference"])].append(r)
    return out


def group_stats(rs: list[dict[str, str]], reference: str) -> dict[str, float]:
    ok = [r for r in rs if r["failed"] != "True"]
    vals = np.array([number(r[error_column(reference)]) for r in ok])
    finite = vals[np.isfinite(vals)]
    mean, mlo, mhi = bootstrap_ci(vals)
    med, dlo, dhi = bootstrap_ci(vals, statistic="median")
    q, qlo, qhi = bootstrap_ci(vals, statistic="iqm")
    return {"n": len(rs), "failed": len(rs) - len(ok), "diverged": sum(r["diverged"] == "True" for r in ok),
            "non_finite": int(vals.size - finite.size),
            "mean": mean, "mean_lo": mlo, "mean_hi": mhi, "median": med, "median_lo": dlo, "median_hi": dhi,
            "iqm": q, "iqm_lo": qlo, "iqm_hi": qhi, "max": float(finite.max()) if finite.size else math.nan,
            "n_above": int((finite > TAIL * np.median(finite)).sum()) if finite.size else 0,
            "share_above": share_above(vals, TAIL),
            "ct_p50_ms": float(np.median([number(r["ct_p50_ms"]) for r in ok])) if ok else math.nan,
            "ct_p95_ms": float(np.median([number(r["ct_p95_ms"]) for r in ok])) if ok else math.nan}


def f3(v: float) -> str:
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.3f}" if 1e-3 <= abs(v) < 100 else f"{v:.2e}"


def holds(stats: dict[str, dict[str, float]]) -> bool:
    """No episode above TAIL x its family's median on any family, every episode finished and finite."""
    return all(s["n_above"] == 0 and s["failed"] == 0 and s["non_finite"] == 0 for s in stats.values()) and \
        len(stats) == len(FAMILIES)


def run_ablation(run: Path, workers: int) -> list[dict[str, str]]:
    """Van der Pol sine and irregular at the default horizons, with and without the disturbance estimate."""
    specs = tuple(AgentSpec(a, options=(("disturbance_gain", 0.0),)) for a in ABLATION_AGENTS)
    config = EvalConfig(envs=(VDP,), references=ABLATION_FAMILIES, seeds=tuple(range(10)), agents=specs)
    return evaluate(config, run, agents.make, executor=make_executor("local", workers))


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
    return {"sat": number(r["saturation_0"]), "sat_late": float(np.mean(np.abs(u[late]) >= 10.0 - 1e-9)),
            "jump": float(abs(ref[0] - y[0])), "f_ref": dominant_frequency(t, ref), "f_y": dominant_frequency(t, y),
            "amp_y": float(np.ptp(y[t >= 2.0]) / 2), "amp_r": float(np.ptp(ref[t >= 2.0]) / 2),
            "err": number(r["nrmse_worst"])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "horizons")
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    p.add_argument("--no-run", action="store_true", help="only write the page from the run directories")
    p.add_argument("--only", nargs="+", default=None, help=f"studies to run (default all: {list(STUDIES)})")
    args = p.parse_args(argv)
    info = git_commit()
    args.runs.mkdir(parents=True, exist_ok=True)
    walls = json.loads((args.runs / "walls.json").read_text()) if (args.runs / "walls.json").is_file() else {}
    if not args.no_run:
        for name in args.only or (*STUDIES, "ablation"):
            t0 = time.perf_counter()
            if name == "ablation":
                run_ablation(args.runs / "ablation", args.workers)
            else:
                code = sweep_main(["--study", str(ROOT / "studies" / f"{name}.toml"), "--out", str(args.runs / name),
                                   "--workers", str(args.workers), "--no-figures"])
                if code != 0:
                    return code
            walls[name] = walls.get(name, 0.0) + time.perf_counter() - t0  # a resumed run adds its part
            (args.runs / "walls.json").write_text(json.dumps(walls, indent=1))
    page, data = write_page(args.runs, info, walls)
    (args.docs / "horizons.md").write_text(page)
    (args.docs / "horizons.json").write_text(json.dumps(data, indent=1, default=float))
    print(f"wrote {args.docs / 'horizons.md'}")
    return 0


def write_page(runs: Path, info: dict, walls: dict[str, float]) -> tuple[str, dict]:
    groups: dict[tuple[str, str, float, str], list[dict[str, str]]] = {}
    run_of: dict[tuple[str, str], Path] = {}
    present = []
    for name in STUDIES:
        run = runs / name
        if not (run / "metrics.csv").is_file():
            continue
        present.append(name)
        rows = read_rows(run)
        for key, rs in collect(rows).items():
            groups.setdefault(key, []).extend(rs)
            run_of[(key[0], key[1])] = run
    stats = {k: group_stats(rs, k[3]) for k, rs in groups.items()}
    envs = list(dict.fromkeys(k[0] for k in stats))
    agent_names = [a for a in ("nmpc", "snmpc", "pidnmpc", "gnmpc", "rti", "nlmpc") if any(k[1] == a for k in stats)]
    commit = f"{str(info.get('commit'))[:10]}" + (" + uncommitted changes" if info.get("dirty") else "")
    n_eps = sum(len(rs) for rs in groups.values())
    lines = [
        "# Prediction horizons: tracking and compute against the horizon in seconds", "",
        f"Generated by `python scripts/horizons.py` on {datetime.now(timezone.utc).date()} from commit `{commit}`, "
        f"from the run directories of {', '.join(f'`studies/{n}.toml`' for n in present)} "
        f"({n_eps} episodes; wall time of the runs, one worker: "
        + ", ".join(f"{k} {v / 60:.1f} min" for k, v in walls.items()) + "); versions: "
        + ", ".join(f"{k} {v}" for k, v in versions().items() if v) + ".", "",
        "Every plant, every seeded family (a seed draws the reference), 10 seeds per point; the horizon is "
        f"the agent's prediction horizon in seconds at dt = {DT:g} s (`agents.horizon_at`: nMPC's and PIDnMPC's N, "
        "SnMPC's Nu, the full NMPCs' N), everything else at its default. Error: nRMSE of the worst output after "
        "0.5 s (RMSE [output units] on steps, where the reference is constant after the transient and nRMSE is "
        f"undefined). **tail**: episodes above {TAIL:g}x their group's median (the group: plant, agent, horizon, "
        "family). act(): the median over episodes of each episode's p50, measured in this run (one worker beside "
        "another job on the second core). A horizon **holds** on a plant when no family has a tail episode.", ""]
    data: dict = {"commit": info, "groups": {f"{k[0]}|{k[1]}|{k[2]}|{k[3]}": v for k, v in stats.items()}}
    recs: dict[str, dict[str, dict]] = defaultdict(dict)
    for env in envs:
        lines += [f"## {env.split('/')[-1]}", ""]
        for agent in agent_names:
            hs = sorted({k[2] for k in stats if k[0] == env and k[1] == agent})
            if not hs:
                continue
            default = round(agents.default_horizon(agent) * DT, 9)
            lines += [f"### {agent} (default {default:g} s)", "",
                      "| horizon [s] | family | mean [95 % CI] | median [95 % CI] | IQM [95 % CI] | max | tail | "
                      "act() p50 [ms] |", "|---|---|---|---|---|---|---|---|"]
            summary = []
            for h in hs:
                fam = {f: stats[(env, agent, h, f)] for f in FAMILIES if (env, agent, h, f) in stats}
                for f, s in fam.items():
                    bad = f" ({s['failed']} failed)" if s["failed"] else ""
                    lines.append(f"| {h:g}{' (default)' if h == default else ''} | {f} | {f3(s['mean'])} "
                                 f"[{f3(s['mean_lo'])}, {f3(s['mean_hi'])}] | {f3(s['median'])} [{f3(s['median_lo'])}, "
                                 f"{f3(s['median_hi'])}] | {f3(s['iqm'])} [{f3(s['iqm_lo'])}, {f3(s['iqm_hi'])}] | "
                                 f"{f3(s['max'])} | {s['n_above']}/{s['n'] - s['failed']}{bad} | {s['ct_p50_ms']:.4f} |")
                ct = float(np.median([s["ct_p50_ms"] for s in fam.values()]))
                summary.append((h, holds(fam), sum(s["n_above"] for s in fam.values()), ct, fam))
            lines.append("")
            ok = [x for x in summary if x[1]]
            best = min(ok, key=lambda x: (x[3], x[0])) if ok else None
            lines.append("Holds (no tail episode on any family) at: "
                         + (", ".join(f"{h:g} s" for h, good, *_ in summary if good) or "**no horizon**")
                         + ". Tail episodes per horizon: "
                         + ", ".join(f"{h:g} s: {n}" for h, _, n, *_ in summary) + ".")
            if best:
                lines.append(f"Lowest act() p50 that holds: **{best[0]:g} s** ({best[3]:.4f} ms).")
            lines.append("")
            recs[env][agent] = {"default_s": default, "holds_at": [h for h, good, *_ in summary if good],
                                "lowest_compute_holding": best[0] if best else None,
                                "tails": {str(h): n for h, _, n, *_ in summary}}
    data["recommendation_inputs"] = recs
    lines += trapped_section(groups, run_of, runs, stats)
    return "\n".join(lines) + "\n", data


def trapped_section(groups, run_of, runs: Path, stats) -> list[str]:
    """The Van der Pol episodes that lose the reference, against those that do not."""
    lines = ["## Van der Pol: the episodes that lose the reference", ""]
    feats: dict[tuple[str, float, str], list[tuple[bool, dict[str, float], dict[str, str]]]] = defaultdict(list)
    for (env, agent, h, fam), rs in groups.items():
        if env != VDP or fam == "step":
            continue
        med = stats[(env, agent, h, fam)]["median"]
        for r in rs:
            if r["failed"] == "True":
                continue
            f = episode_features(run_of[(env, agent)], r)
            feats[(agent, h, fam)].append((f["err"] > TAIL * med, f, r))
    lines += ["Per agent at its default horizon and at 1 s, sine and irregular families: trapped = above "
              f"{TAIL:g}x the group's median. sat: share of the whole episode with |u| at the limit (10); sat after "
              "2 s; jump: |r(0) - y(0)|; f_ref, f_y: dominant frequency of the reference and of the output after "
              "2 s [Hz]; amp: half the peak-to-peak of y and r after 2 s. Means over the episodes of each kind.", "",
              "| agent | horizon [s] | family | kind | n | nRMSE | sat | sat after 2 s | jump | f_ref | f_y | amp y / r |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (agent, h, fam), items in sorted(feats.items()):
        default = round(agents.default_horizon(agent) * DT, 9)
        if h not in (default, 1.0) or fam not in ("sine", "irregular"):
            continue
        for kind in (True, False):
            sel = [f for t, f, _ in items if t == kind]
            if not sel:
                continue
            m = {k: float(np.mean([f[k] for f in sel])) for k in sel[0]}
            lines.append(f"| {agent} | {h:g} | {fam} | {'trapped' if kind else 'tracks'} | {len(sel)} | {f3(m['err'])} | "
                         f"{m['sat']:.2f} | {m['sat_late']:.2f} | {m['jump']:.2f} | {m['f_ref']:.2f} | {m['f_y']:.2f} | "
                         f"{m['amp_y']:.2f} / {m['amp_r']:.2f} |")
    lines.append("")
    # which seeds are trapped, per agent (default horizon), to see whether they share the reference
    lines += ["Trapped seeds at the default horizon (sine, irregular):", ""]
    for (agent, h, fam), items in sorted(feats.items()):
        if h != round(agents.default_horizon(agent) * DT, 9) or fam not in ("sine", "irregular"):
            continue
        seeds = [r["seed"] for t, _, r in items if t]
        lines.append(f"- {agent} {fam}: seeds {', '.join(seeds) if seeds else 'none'}")
    lines.append("")
    abl = runs / "ablation"
    if (abl / "metrics.csv").is_file():
        rows = read_rows(abl)
        lines += ["Disturbance estimate off (`disturbance_gain=0`) at the default horizon, against on "
                  "(the study's nominal point), 10 seeds:", "",
                  "| agent | family | gain | mean | median | max | tail |", "|---|---|---|---|---|---|---|"]
        for agent in ABLATION_AGENTS:
            for fam in ABLATION_FAMILIES:
                on = groups.get((VDP, agent, round(agents.default_horizon(agent) * DT, 9), fam), [])
                off = [r for r in rows if spec_from_json(r["spec"]).agent == agent and r["reference"] == fam]
                for gain, rs in (("0.5 (default)", on), ("0", off)):
                    if not rs:
                        continue
                    s = group_stats(rs, fam)
                    lines.append(f"| {agent} | {fam} | {gain} | {f3(s['mean'])} | {f3(s['median'])} | {f3(s['max'])} | "
                                 f"{s['n_above']}/{s['n'] - s['failed']} |")
        lines.append("")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
