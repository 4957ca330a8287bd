"""RL off-nominal: the levers that make PPO hold under a constant input disturbance, a changed true plant and
references beyond the input limits, chosen by ablation on validation episodes (``make rl-offnominal``,
docs/rl_offnominal.md).

    python -m experiments.rl.offnominal [--envs ID ...] [--seeds 0 1] [--workers 2] [--runs DIR] [--docs DIR]
                                         [--train-only]

Every lever is ``BASE`` (the shipped PPO, ``SHIPPED["ppo"]``: no randomisation, no history) with a
few fields replaced, trained at the shipped budget on the training seeds. The base row's models are the earlier
shipped ones where their stored config is ``BASE`` (``adopt_shipped`` copies them into ``--runs`` before the
shipped models are replaced), trained otherwise. Each model and nMPC (the reference, with its nominal model) are
evaluated by the harness on *validation* episodes (evaluation seeds ``VALIDATION_SEEDS``, never the seeds of the
results page's targets) under each condition of ``CONDITIONS``:

- nominal: the four seeded families;
- disturbance: a constant input disturbance of ``DISTURBANCE`` x the input limit, on sine and irregular;
- plant x0.7 / x1.3: the true plant's mismatch field scaled (every model nominal), on sine and irregular;
- beyond the limits: the yardstick's references the input limits cannot follow (``experiments.yardstick``,
  section 6; fixed, so one episode each).

The table gives each lever's nRMSE (mean over training seeds x episodes) and its ratio to nMPC's under the same
condition. Trainings and episodes are kept in ``--runs``: an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.rl.config import DR_LEVERS, SHIPPED, TrainConfig
from agents.rl.training import randomize_plant
from nmpc_gym.references import FAMILIES

ENVS = ("nmpc_gym/TwoLinkArm-v0", "nmpc_gym/InvertedPendulum-v0")
# the levers trained per plant (default: all); the pendulum's: the base, the chosen lever and it with the plant too
PLANT_LEVERS = {"nmpc_gym/InvertedPendulum-v0": ("none", "disturbance + history", "disturbance + plant + history")}
DISTURBANCE = 0.1  # the constant input disturbance of the evaluation, x the input limit (the results page's)
PLANT_FACTORS = (0.7, 1.3)
VALIDATION_SEEDS = tuple(range(100, 110))  # the ablation's episodes; the results page's targets use 0-9
SHIPPED_SEEDS = (0, 1)


# the reference row: the shipped PPO (the agent ppo: no randomisation, no history)
BASE: TrainConfig = SHIPPED["ppo"]
PLANT_RANDOMIZE = (0.4, 0.1)  # the plant lever: randomize_plant(env, fraction, others)
# the disturbance range (beyond the evaluation's 0.1) and the history length: ppo_dr's (DR_LEVERS), the chosen levers
TRAIN_DISTURBANCE, HISTORY = DR_LEVERS["disturbance"], DR_LEVERS["history"]
# (name, what it changes, fields of BASE replaced: a function of the env id)
LEVERS: tuple[tuple[str, str, Any], ...] = (
    ("none", "the PPO shipped before these levers (docs/rl_ablation.md's), no randomisation", lambda env: {}),
    (
        "disturbance",
        f"a constant input disturbance drawn per episode in +-{TRAIN_DISTURBANCE} x the limit",
        lambda env: {"disturbance": TRAIN_DISTURBANCE},
    ),
    (
        "disturbance + history",
        "and the errors and inputs of the last 4 periods in the features (frame stacking)",
        lambda env: {"disturbance": TRAIN_DISTURBANCE, "history": HISTORY},
    ),
    (
        "disturbance + plant",
        "and every physical field of the true plant drawn per episode (mismatch field 1 +- 0.4, others 1 +- 0.1: "
        "randomize_plant(env, 0.4, 0.1))",
        lambda env: {"disturbance": TRAIN_DISTURBANCE, "randomize": randomize_plant(env, *PLANT_RANDOMIZE)},
    ),
    (
        "disturbance + plant + history",
        "the plant randomisation and the history together",
        lambda env: {
            "disturbance": TRAIN_DISTURBANCE,
            "randomize": randomize_plant(env, *PLANT_RANDOMIZE),
            "history": HISTORY,
        },
    ),
)


def lever_config(env_id: str, lever: str, seed: int) -> TrainConfig:
    """``BASE`` with the lever's fields and the seed (budget and validation as shipped)."""
    fields = {name: fn for name, _, fn in LEVERS}
    if lever not in fields:
        raise ValueError(f"unknown lever {lever!r}; valid: {list(fields)}")
    return replace(BASE, **fields[lever](env_id), seed=seed)


def levers_of(env_id: str) -> tuple[str, ...]:
    """The levers trained and evaluated on a plant."""
    return PLANT_LEVERS.get(env_id, tuple(name for name, _, _ in LEVERS))


def slug(name: str) -> str:
    return name.replace(" + ", "_").replace(" ", "_")


def model_path(runs: Path, env_id: str, lever: str, seed: int) -> Path:
    return Path(runs) / "models" / slug(lever) / f"{env_id.split('/')[-1]}_seed{seed}.zip"


def adopt_shipped(runs: Path, envs: tuple[str, ...], seeds: tuple[int, ...]) -> list[Path]:
    """Copy the shipped PPO models (seed 0: ``agents/models``, others: ``agents/models/seeds``) whose stored config
    is the base row's into ``runs`` as that row's models (so they need no training); returns the copies."""
    import shutil

    from agents.rl import MODEL_DIR, default_model_path, read_metadata

    copied = []
    for env in envs:
        for seed in seeds:
            dest = model_path(runs, env, "none", seed)
            src = default_model_path("ppo", env)
            src = src if seed == 0 else MODEL_DIR / "seeds" / f"{src.stem}_seed{seed}.zip"
            if dest.is_file() or not src.is_file():
                continue
            if TrainConfig.from_metadata(read_metadata(src)) != lever_config(env, "none", seed):
                continue
            dest.parent.mkdir(parents=True, exist_ok=True)
            for suffix in (".zip", ".json"):
                shutil.copy(src.with_suffix(suffix), dest.with_suffix(suffix))
            copied.append(dest)
    return copied


def _train_job(job: tuple[str, str, int, str]) -> dict[str, Any] | str:
    from agents.rl.training import train

    env_id, lever, seed, runs = job
    path = model_path(Path(runs), env_id, lever, seed)
    try:
        return train(env_id, lever_config(env_id, lever, seed), out=path.parent, name=path.stem)
    except Exception as exc:  # a failed training is a row of the table, not the end of the run
        return f"{type(exc).__name__}: {exc}"


def train_all(envs: tuple[str, ...], seeds: tuple[int, ...], runs: Path, workers: int) -> dict[str, str]:
    """Train every lever x env x seed whose model is missing (side by side on local processes); returns the
    failures."""
    from experiments.rl.ship import trained
    from nmpc_gym.evaluation.executors import Lost, make_executor

    jobs = [
        (f"{env}/{lever}/{seed}", (env, lever, seed, str(runs)))
        for env in envs
        for lever in levers_of(env)
        for seed in seeds
        if not trained(
            model_path(runs, env, lever, seed).with_suffix(".json"),
            {"env_id": env, "config": lever_config(env, lever, seed)},
        )
    ]
    failures: dict[str, str] = {}
    for key, meta in make_executor("local", workers).map(_train_job, jobs):
        if isinstance(meta, (Lost, str)):
            failures[key] = meta.message if isinstance(meta, Lost) else str(meta)
    return failures


# (condition, references, what the variant changes, target: the largest ratio to nMPC's that holds)
CONDITIONS: tuple[tuple[str, tuple[str, ...], str, float], ...] = (
    ("nominal", FAMILIES, "", 1.5),
    ("disturbance", ("sine", "irregular"), "dist", 2.0),
    ("plant x0.7", ("sine", "irregular"), "plant 0.7", 2.0),
    ("plant x1.3", ("sine", "irregular"), "plant 1.3", 2.0),
    ("beyond the limits", (), "infeasible", 1.5),
)
TARGET_REFS = {"nominal": ("sine", "irregular")}  # the references a condition's target is checked on (default: all)
REFERENCE = "nmpc"  # the yardstick of every ratio: nMPC with its nominal model


def disturbance_of(env_id: str) -> float:
    """The evaluation's constant input disturbance [env units]: DISTURBANCE x the smallest input limit."""
    import gymnasium as gym

    return DISTURBANCE * float(min(gym.make(env_id).unwrapped.task.u_max))


def infeasible_references(env_id: str) -> tuple[str, ...]:
    """The yardstick's references the input limits cannot follow, for this plant (by name)."""
    from experiments.yardstick import INFEASIBLE, reference_name

    return tuple(reference_name(fn) for env, _, fn in INFEASIBLE if env == env_id)


def condition_config(env_id: str, condition: str, variants: tuple[Any, ...], seeds: tuple[int, ...]) -> Any:
    """The harness run of one condition: its references and the variants with the condition applied."""
    from nmpc_gym.evaluation.spec import EvalConfig

    _, refs, change, _ = next(c for c in CONDITIONS if c[0] == condition)
    if change == "infeasible":
        return EvalConfig(envs=(env_id,), references=infeasible_references(env_id), seeds=(0,), variants=variants)
    if change == "dist":
        variants = tuple(replace(v, input_disturbance=disturbance_of(env_id)) for v in variants)
    elif change.startswith("plant"):
        f = float(change.split()[1])
        variants = tuple(replace(v, plant_factors=((None, f),)) for v in variants)
    return EvalConfig(envs=(env_id,), references=refs, seeds=seeds, variants=variants)


def model_variants(runs: Path, env_id: str, seeds: tuple[int, ...]) -> tuple[Any, ...]:
    """nMPC, then every lever x seed whose model exists, labelled "<lever> | <seed>"."""
    from nmpc_gym.evaluation.spec import Variant

    out = [Variant(REFERENCE, label=REFERENCE)]
    for lever, _, _ in LEVERS:
        for seed in seeds:
            path = model_path(runs, env_id, lever, seed)
            if path.is_file():
                out.append(Variant("ppo", options=(("model_path", str(path)),), label=f"{lever} | {seed}"))
    return tuple(out)


def evaluate_all(
    envs: tuple[str, ...],
    seeds: tuple[int, ...],
    runs: Path,
    workers: int,
    eval_seeds: tuple[int, ...],
    accept_changed_code: bool = False,
) -> dict[str, Any]:
    """Every model and nMPC under every condition; returns {env: {condition: {reference: {label: [values]}}}}.
    ``accept_changed_code``: resume run directories other code made (``evaluate``)."""
    import agents
    from nmpc_gym.evaluation.executors import make_executor
    from nmpc_gym.evaluation.report import quality_column
    from nmpc_gym.evaluation.runner import evaluate

    executor = make_executor("local", workers)
    data: dict[str, Any] = {}
    for env in envs:
        variants = model_variants(runs, env, seeds)
        per: dict[str, Any] = {}
        for condition, _, _, _ in CONDITIONS:
            values: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
            rows = []
            for v in variants:  # a run directory per model: a lever trained later adds directories, changes none
                config = condition_config(env, condition, (v,), eval_seeds)
                where = f"{env.split('/')[-1]}_{slug(condition)}/{slug(v.name.replace(' | ', '_seed'))}"
                rows += evaluate(
                    config,
                    runs / "eval" / where,
                    agents.make,
                    executor=executor,
                    accept_changed_code=accept_changed_code,
                )
            for r in rows:
                bad = r["failed"] or r["diverged"] == "True"
                v = float(r[quality_column(r["reference"])]) if not bad else float("inf")
                values[r["reference"]][r["variant"]].append(v)
            per[condition] = {ref: dict(v) for ref, v in values.items()}
        data[env] = per
    return data


def summarise(data: dict[str, Any]) -> dict[str, Any]:
    """Per env, condition and lever: the mean and median error over training seeds x episodes (pooled over the
    condition's target references, each reference's error divided by nMPC's mean there), and whether the
    condition's target holds on both."""
    out: dict[str, Any] = {}
    for env, per in data.items():
        rows: dict[str, Any] = {}
        for condition, _, _, limit in CONDITIONS:
            refs = TARGET_REFS.get(condition) or tuple(per[condition])
            for lever, _, _ in LEVERS:
                ratios_mean, ratios_median = [], []
                for ref in refs:
                    by = per[condition].get(ref, {})
                    ref_vals = by.get(REFERENCE, [])
                    vals = [v for label, vs in by.items() if label.split(" | ")[0] == lever for v in vs]
                    if not vals or not ref_vals:
                        continue
                    ratios_mean.append(float(np.mean(vals)) / float(np.mean(ref_vals)))
                    ratios_median.append(float(np.median(vals)) / float(np.median(ref_vals)))
                if not ratios_mean:
                    continue
                mean, median = (
                    float(np.exp(np.mean(np.log(ratios_mean)))),
                    float(np.exp(np.mean(np.log(ratios_median)))),
                )
                rows.setdefault(lever, {})[condition] = {
                    "ratio_mean": mean,
                    "ratio_median": median,
                    "limit": limit,
                    "holds": bool(mean <= limit and median <= limit),
                }
        out[env] = rows
    return out


def chosen(summary: dict[str, Any]) -> str:
    """Of the levers evaluated on every plant, the one that holds the most targets (ties: the lowest
    geometric-mean ratio)."""
    everywhere = [lever for lever, _, _ in LEVERS if all(lever in rows for rows in summary.values())]

    def key(lever: str) -> tuple[int, float]:
        cells = [c for rows in summary.values() for c in rows[lever].values()]
        return (-sum(c["holds"] for c in cells), float(np.mean([math.log(c["ratio_mean"]) for c in cells])))

    return min(everywhere, key=key)


def markdown(data: dict[str, Any], summary: dict[str, Any], meta: dict[str, Any], command: str, provenance: str) -> str:
    conds = [c for c, _, _, _ in CONDITIONS]
    lines = [
        "# RL off-nominal: the levers, chosen on validation",
        "",
        f"Generated by `{command}`; {provenance}.",
        "",
        'PPO at the shipped budget: the shipped configuration (`agents.rl.config.SHIPPED["ppo"]`, no '
        "randomisation, no history) with one lever set, "
        f"training seeds {meta['seeds']}, against nMPC (nominal model) under the same condition, on validation "
        f"episodes (evaluation seeds {meta['eval_seeds'][0]}-{meta['eval_seeds'][-1]}; the results page's targets "
        "use seeds 0-9). Conditions: nominal (the four families; target on sine and irregular), a constant input "
        f"disturbance of {DISTURBANCE} x the input limit (sine, irregular), the true plant's mismatch field x0.7 and "
        "x1.3 with every model nominal (sine, irregular), and the yardstick's references the input limits cannot "
        "follow (its section 6; one fixed episode each). Each cell: the lever's error over nMPC's, mean / median "
        "over training seeds x episodes (geometric mean over the references); bold: the target "
        "(nominal and beyond the limits <= 1.5x, disturbance and plant <= 2x) missed on the mean or the median. "
        "nRMSE of the worst output (RMSE on steps); a diverged episode counts as infinite.",
        "",
    ]
    for lever, what, _ in LEVERS:
        lines.append(f"- **{lever}**: {what}")
    for env, rows in summary.items():
        lines += ["", f"## {env.split('/')[-1]}", "", "| lever | " + " | ".join(conds) + " | targets held |",
                  "|---" * (len(conds) + 2) + "|"]  # fmt: skip
        for lever, _, _ in LEVERS:
            if lever not in rows:
                continue
            cells, held = [], 0
            for c in conds:
                cell = rows[lever].get(c)
                if cell is None:
                    cells.append("")
                    continue
                text = f"{cell['ratio_mean']:.2f} / {cell['ratio_median']:.2f}"
                cells.append(text if cell["holds"] else f"**{text}**")
                held += cell["holds"]
            lines.append(f"| {lever} | " + " | ".join(cells) + f" | {held} of {len(rows[lever])} |")
        lines += ["", "nMPC's error (mean over episodes) per condition and reference:", ""]
        for c in conds:
            per = data[env][c]
            vals = ", ".join(f"{ref} {np.mean(v[REFERENCE]):.4f}" for ref, v in per.items() if REFERENCE in v)
            lines.append(f"- {c}: {vals}")
    lines += [
        "",
        f"Chosen (of the levers evaluated on every plant, the most targets held; ties: the lowest mean ratio): "
        f"**{meta['chosen']}**.",
    ]
    lines += ["", "Training cost (one core each, two side by side): " + meta["train_cost"] + "."]
    return "\n".join(lines) + "\n"


def train_cost(runs: Path, envs: tuple[str, ...], seeds: tuple[int, ...]) -> str:
    parts = []
    for env in envs:
        for lever, _, _ in LEVERS:
            walls = [
                json.loads(model_path(runs, env, lever, s).with_suffix(".json").read_text())["train_wall_s"]
                for s in seeds
                if model_path(runs, env, lever, s).is_file()
            ]
            if walls:
                parts.append(f"{env.split('/')[-1]} {lever} {np.mean(walls) / 60:.1f} min")
    return "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    from experiments.pages import add_accept_argument, code_note, commit_label, made_at, versions_text
    from nmpc_gym.evaluation.provenance import git_commit

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(ENVS))
    p.add_argument("--seeds", type=int, nargs="+", default=list(SHIPPED_SEEDS))
    p.add_argument("--eval-seeds", type=int, nargs="+", default=list(VALIDATION_SEEDS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs", type=Path, default=Path("runs/rl_offnominal"))
    p.add_argument("--docs", type=Path, default=Path("docs"))
    p.add_argument("--train-only", action="store_true", help="train the missing models, evaluate nothing")
    add_accept_argument(p)
    args = p.parse_args(argv)
    envs, seeds = tuple(args.envs), tuple(args.seeds)
    t0 = time.perf_counter()
    adopt_shipped(args.runs, envs, seeds)
    failures = train_all(envs, seeds, args.runs, args.workers)
    print(f"trainings done in {time.perf_counter() - t0:.0f} s; failures: {failures or 'none'}", flush=True)
    if args.train_only:
        return 0
    git = git_commit()
    t1 = time.perf_counter()
    data = evaluate_all(envs, seeds, args.runs, args.workers, tuple(args.eval_seeds), args.accept_changed_code)
    summary = summarise(data)
    meta = {
        "envs": list(envs),
        "seeds": list(seeds),
        "eval_seeds": list(args.eval_seeds),
        "levers": [
            {"name": n, "change": w, "fields": {e: lever_config(e, n, 0).to_json() for e in envs}} for n, w, _ in LEVERS
        ],
        "chosen": chosen(summary),
        "failures": failures,
        "train_cost": train_cost(args.runs, envs, seeds),
        "eval_wall_s": time.perf_counter() - t1,
        "git": git,
    }
    command = "python -m experiments.rl.offnominal " + " ".join(argv if argv is not None else sys.argv[1:])
    made = sorted({made_at(p.parent) for p in (args.runs / "eval").rglob("run.json")})
    provenance = (
        f"commit `{commit_label(git)}` (episodes from run directories created at {', '.join(made)}); evaluation "
        f"{meta['eval_wall_s'] / 60:.1f} min in the last invocation; {versions_text()}"
    ) + (f". {note}".rstrip(".") if (note := code_note(args.runs / "eval")) else "")
    args.docs.mkdir(parents=True, exist_ok=True)
    (args.docs / "rl_offnominal.json").write_text(
        json.dumps({"meta": meta, "summary": summary, "data": data}, indent=1, default=float)
    )
    (args.docs / "rl_offnominal.md").write_text(markdown(data, summary, meta, command.strip(), provenance))
    print(f"wrote {args.docs / 'rl_offnominal.md'}; chosen: {meta['chosen']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
