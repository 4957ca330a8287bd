"""The PPO budget curve: one training per budget and seed (not checkpoints of one long run: the learning rate
decays linearly to zero over each training's own budget), quality against env steps and against wall-clock time
(``make rl-budget``, docs/rl_budget.md and docs/rl_budget.png).

    python -m experiments.rl.budget [--env ID] [--lever NAME] [--budgets 0.5 1 2 5 10 20] [--seeds 0 1 2]
                                    [--workers 2] [--runs DIR] [--docs DIR] [--train-only]

The config is ``experiments.rl.offnominal.lever_config`` of the lever (its seed and ``steps`` replaced; the
validation every 250k steps as shipped). Each model and nMPC are evaluated by the harness on the seeded families
(evaluation seeds ``EVAL_SEEDS``, the validation episodes of the off-nominal ablation), nominal and under the
ablation's constant input disturbance. Finished trainings and episodes in ``--runs`` are kept: an interrupted run
trains only the missing models (an interrupted training restarts from its start; its checkpoints every 1M steps
stay in its directory).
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

from agents.rl.config import TrainConfig
from experiments.rl import offnominal
from nmpc_gym.references import FAMILIES

BUDGETS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0)  # [M env steps]
SEEDS = (0, 1, 2)
EVAL_SEEDS = offnominal.VALIDATION_SEEDS
REFERENCES = FAMILIES
DEFAULT_LEVER = "none"  # the shipped PPO (ppo); "disturbance + history" is ppo_dr's
ADOPT_FROM = (Path("runs/rl_offnominal/models"),)  # models of the same configs trained elsewhere (and MODEL_DIR)


def budget_config(env_id: str, lever: str, budget: float, seed: int) -> TrainConfig:
    """The lever's config at ``budget`` M steps and ``seed``."""
    if budget <= 0:
        raise ValueError(f"a budget is a positive number of M env steps, got {budget!r}")
    return replace(offnominal.lever_config(env_id, lever, seed), steps=int(round(budget * 1e6)))


def model_path(runs: Path, env_id: str, lever: str, budget: float, seed: int) -> Path:
    return Path(runs) / "models" / offnominal.slug(lever) / f"{env_id.split('/')[-1]}_{budget:g}M_seed{seed}.zip"


def _train_job(job: tuple[str, str, float, int, str]) -> dict[str, Any] | str:
    from agents.rl.training import train

    env_id, lever, budget, seed, runs = job
    path = model_path(Path(runs), env_id, lever, budget, seed)
    try:
        return train(env_id, budget_config(env_id, lever, budget, seed), out=path.parent, name=path.stem)
    except Exception as exc:  # a failed training is a gap in the curve, not the end of the run
        return f"{type(exc).__name__}: {exc}"


def train_all(env_id: str, lever: str, budgets: tuple[float, ...], seeds: tuple[int, ...], runs: Path, workers: int):
    """Train the missing models, the largest budgets first (they bound the wall-clock time of the run)."""
    from nmpc_gym.evaluation.executors import Lost, make_executor

    from agents.rl import MODEL_DIR
    from experiments.rl.ship import adopt_models, trained

    wanted = [
        (env_id, budget_config(env_id, lever, b, s), model_path(runs, env_id, lever, b, s))
        for b in budgets
        for s in seeds
    ]
    for path in adopt_models([MODEL_DIR, *ADOPT_FROM], wanted):  # the shipped models are points of the curve
        print(f"adopted {path}")
    jobs = [
        (f"{budget:g}M/{seed}", (env_id, lever, budget, seed, str(runs)))
        for budget in sorted(budgets, reverse=True)
        for seed in seeds
        if not trained(
            model_path(runs, env_id, lever, budget, seed).with_suffix(".json"),
            {"env_id": env_id, "config": budget_config(env_id, lever, budget, seed)},
        )
    ]
    failures = {}
    for key, meta in make_executor("local", workers).map(_train_job, jobs):
        if isinstance(meta, (Lost, str)):
            failures[key] = meta.message if isinstance(meta, Lost) else str(meta)
    return failures


def evaluate_curve(
    env_id: str,
    lever: str,
    budgets: tuple[float, ...],
    seeds: tuple[int, ...],
    runs: Path,
    workers: int,
    accept_changed_code: bool = False,
) -> dict[str, Any]:
    """Each trained model and nMPC, nominal and disturbed; per budget and seed: the error over nMPC's (geometric
    mean over the references of the mean over episodes), the training's steps and wall-clock time.
    ``accept_changed_code``: resume run directories other code made (``evaluate``)."""
    import agents
    from nmpc_gym.evaluation.executors import make_executor
    from nmpc_gym.evaluation.report import quality_column
    from nmpc_gym.evaluation.runner import evaluate
    from nmpc_gym.evaluation.spec import EvalConfig, Variant

    variants = [Variant(offnominal.REFERENCE, label=offnominal.REFERENCE)]
    metas = {}
    for budget in budgets:
        for seed in seeds:
            path = model_path(runs, env_id, lever, budget, seed)
            if path.is_file():
                metas[(budget, seed)] = json.loads(path.with_suffix(".json").read_text())
                variants.append(Variant("ppo", options=(("model_path", str(path)),), label=f"{budget:g}M | {seed}"))
    executor = make_executor("local", workers)
    d = offnominal.disturbance_of(env_id)
    out: dict[str, Any] = {"points": []}
    values: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for condition, refs, vs in (
        ("nominal", REFERENCES, variants),
        ("disturbance", ("sine", "irregular"), [replace(v, input_disturbance=d) for v in variants]),
    ):
        for v in vs:  # a run directory per model: a model trained later adds a directory, changes none
            config = EvalConfig(envs=(env_id,), references=refs, seeds=EVAL_SEEDS, variants=(v,))
            name = f"{env_id.split('/')[-1]}_{condition}/{offnominal.slug(v.name.replace(' | ', '_seed'))}"
            for r in evaluate(
                config, runs / "eval" / name, agents.make, executor=executor, accept_changed_code=accept_changed_code
            ):
                bad = r["failed"] or r["diverged"] == "True"
                values[(condition, r["reference"], r["variant"])].append(
                    math.inf if bad else float(r[quality_column(r["reference"])])
                )
    for (budget, seed), meta in sorted(metas.items()):
        point = {"budget_M": budget, "seed": seed, "steps": meta["steps"], "train_wall_s": meta["train_wall_s"]}
        for condition, refs in (("nominal", REFERENCES), ("disturbance", ("sine", "irregular"))):
            ratios = [
                np.mean(values[(condition, ref, f"{budget:g}M | {seed}")])
                / np.mean(values[(condition, ref, offnominal.REFERENCE)])
                for ref in refs
            ]
            point[condition] = float(np.exp(np.mean(np.log(ratios))))
        out["points"].append(point)
    out["nmpc"] = {f"{c} {ref}": float(np.mean(v)) for (c, ref, a), v in values.items() if a == offnominal.REFERENCE}
    return out


def figure(data: dict[str, Any], path: Path) -> None:
    """Quality against env steps and against wall-clock time: each seed's points and the mean over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = data["points"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key, label in ((axes[0], "steps", "env steps"), (axes[1], "train_wall_s", "training wall-clock [min]")):
        for condition, color in (("nominal", "tab:blue"), ("disturbance", "tab:red")):
            scale = 1 / 60 if key == "train_wall_s" else 1.0
            xs = [p[key] * scale for p in points]
            ax.scatter(xs, [p[condition] for p in points], s=14, color=color, alpha=0.5)
            budgets = sorted({p["budget_M"] for p in points})
            mx = [np.mean([p[key] * scale for p in points if p["budget_M"] == b]) for b in budgets]
            my = [np.exp(np.mean([np.log(p[condition]) for p in points if p["budget_M"] == b])) for b in budgets]
            ax.plot(mx, my, "-o", color=color, label=f"{condition} (geometric mean over seeds)")
        ax.axhline(1.0, color="k", lw=0.8, ls="--", label="nMPC")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("error / nMPC's")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"PPO budget curve ({data['env_id'].split('/')[-1]}, lever: {data['lever']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(data: dict[str, Any], command: str, provenance: str) -> str:
    lines = [
        f"# PPO budget curve ({data['env_id'].split('/')[-1]})",
        "",
        f"Generated by `{command}`; {provenance}.",
        "",
        f"PPO with the off-nominal lever **{data['lever']}** (docs/rl_offnominal.md; none: the shipped `ppo`), one "
        "training per budget and "
        f"seed (training seeds {data['seeds']}), evaluated on the seeded families (evaluation seeds "
        f"{EVAL_SEEDS[0]}-{EVAL_SEEDS[-1]}) nominal and with the constant input disturbance of "
        f"{offnominal.DISTURBANCE} x the limit (sine, irregular). Error: the model's over nMPC's (nRMSE of the worst "
        "output, RMSE on steps; mean over episodes, geometric mean over the references); training time on one core "
        "(two trainings side by side).",
        "",
        "![budget curve](rl_budget.png)",
        "",
        "| budget [M steps] | seeds | nominal / nMPC (mean over seeds; worst seed) | disturbed / nMPC (mean; worst) "
        "| training [min] (mean) |",
        "|---|---|---|---|---|",
    ]
    for budget in sorted({p["budget_M"] for p in data["points"]}):
        ps = [p for p in data["points"] if p["budget_M"] == budget]
        nom, dist = [p["nominal"] for p in ps], [p["disturbance"] for p in ps]
        lines.append(
            f"| {budget:g} | {len(ps)} | {np.exp(np.mean(np.log(nom))):.2f}; {max(nom):.2f} | "
            f"{np.exp(np.mean(np.log(dist))):.2f}; {max(dist):.2f} | "
            f"{np.mean([p['train_wall_s'] for p in ps]) / 60:.1f} |"
        )
    missing = [f"{b:g}M" for b in data["budgets"] if not any(p["budget_M"] == b for p in data["points"])]
    if missing:
        lines += ["", f"Not trained yet: {', '.join(missing)} (`--train-only` trains them; finished ones are kept)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from experiments.pages import add_accept_argument, code_note, commit_label, versions_text
    from nmpc_gym.evaluation.provenance import git_commit

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="nmpc_gym/TwoLinkArm-v0")
    p.add_argument("--lever", default=DEFAULT_LEVER)
    p.add_argument("--budgets", type=float, nargs="+", default=list(BUDGETS))
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs", type=Path, default=Path("runs/rl_budget"))
    p.add_argument("--docs", type=Path, default=Path("docs"))
    p.add_argument("--train-only", action="store_true")
    p.add_argument("--skip-training", action="store_true", help="evaluate the models trained so far")
    add_accept_argument(p)
    args = p.parse_args(argv)
    budgets, seeds = tuple(args.budgets), tuple(args.seeds)
    budget_config(args.env, args.lever, budgets[0], seeds[0])  # an unknown lever or bad budget: fail now
    failures = {} if args.skip_training else train_all(args.env, args.lever, budgets, seeds, args.runs, args.workers)
    print(f"trainings done; failures: {failures or 'none'}", flush=True)
    if args.train_only:
        return 0
    git, t0 = git_commit(), time.perf_counter()
    data = evaluate_curve(args.env, args.lever, budgets, seeds, args.runs, args.workers, args.accept_changed_code)
    data.update(env_id=args.env, lever=args.lever, budgets=list(budgets), seeds=list(seeds), failures=failures, git=git)
    command = "python -m experiments.rl.budget " + " ".join(argv if argv is not None else sys.argv[1:])
    provenance = (
        f"commit `{commit_label(git)}`; evaluation {(time.perf_counter() - t0) / 60:.1f} min; {versions_text()}"
    ) + (f". {note}".rstrip(".") if (note := code_note(args.runs / "eval")) else "")
    args.docs.mkdir(parents=True, exist_ok=True)
    (args.docs / "rl_budget.json").write_text(json.dumps(data, indent=1, default=float))
    figure(data, args.docs / "rl_budget.png")
    (args.docs / "rl_budget.md").write_text(markdown(data, command.strip(), provenance))
    print(f"wrote {args.docs / 'rl_budget.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
