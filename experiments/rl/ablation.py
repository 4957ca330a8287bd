"""The RL ablation: each lever of the training objective switched against the PPO configuration of the recorded
search, same seeds and budget, scored on the evaluation episodes (``make rl-ablation``, docs/rl_ablation.md).
The shipped configuration (``agents.rl.config.SHIPPED["ppo"]``) is that base with the levers the ablation found
to help.

    python -m experiments.rl.ablation [--env ID] [--steps N] [--seeds 0 1] [--workers 1] [--runs DIR] [--docs DIR]

Every variant is ``train(env, variant_config(lever, seed, steps))`` (``BASE`` with the lever's fields) for each
training seed; every model is evaluated by the harness (``nmpc_gym.evaluation.runner.evaluate``) on the seeded
families (evaluation seeds 0-9, never seen in training or validation). Models and run directories are kept in
``--runs``: an interrupted ablation resumes (finished trainings are not repeated, finished episodes are not re-run).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.rl.config import SHIPPED, TrainConfig
from nmpc_gym.references import FAMILIES

# the search's configuration (the reference row): the shipped PPO minus the lever the ablation added (the
# tolerance reward)
BASE: TrainConfig = replace(SHIPPED["ppo"], tolerance=None)
# (name, what it changes, TrainConfig fields replaced in BASE)
VARIANTS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("search best", "the best of the recorded PPO search (docs/rl_tuning_ppo.md)", {}),
    ("env reward", "the env's reward (input size penalised) instead of the input-rate reward", {"reward": "env"}),
    ("incremental", "the policy outputs the action's change (0.1 of the range per step at most)", {"increment": 0.1}),
    ("tolerance", "+ the tolerance bonus, its width annealed from 1 to 0.05 error scales", {"tolerance": (1.0, 0.05)}),
    ("no preview", "error features at the current sample only (no look-ahead)", {"preview_steps": (0,)}),
    (
        "short preview",
        "look-ahead to 4 samples (default: to 32, beyond every MPC horizon)",
        {"preview_steps": (0, 1, 2, 4)},
    ),
    ("normalize", "observations normalised by running statistics (VecNormalize)", {"normalize": True}),
)
EVAL_SEEDS = tuple(range(10))


def variant_config(lever: dict[str, Any], seed: int, steps: int) -> TrainConfig:
    """BASE with a variant's lever, the seed and the budget (validated 8 times, checkpointed at the end)."""
    return replace(BASE, **lever, seed=seed, steps=steps, eval_freq=max(steps // 8, 1), checkpoint_freq=steps)


def _train_job(job: tuple[str, int, int, str, dict[str, Any]]) -> dict[str, Any] | str:
    from agents.rl.training import train

    env_id, seed, steps, out, lever = job
    try:
        return train(env_id, variant_config(lever, seed, steps), out=Path(out), name=f"ppo_seed{seed}")
    except Exception as exc:  # a failed variant is a row of the table, not the end of the ablation
        return f"{type(exc).__name__}: {exc}"


def slug(name: str) -> str:
    return name.replace(" ", "_")


def run(
    env_id: str, steps: int, seeds: tuple[int, ...], runs: Path, workers: int = 1, accept_changed_code: bool = False
) -> dict[str, Any]:
    """Train (or reuse) every variant x seed, evaluate each model; returns the table's data."""
    import agents
    from nmpc_gym.evaluation.executors import Lost, make_executor
    from nmpc_gym.evaluation.report import quality_column
    from nmpc_gym.evaluation.spec import EvalConfig, Variant
    from nmpc_gym.evaluation.runner import evaluate

    runs = Path(runs)
    executor = make_executor("local", workers)
    jobs = []
    for name, _, lever in VARIANTS:
        for seed in seeds:
            out = runs / slug(name)
            if not (out / f"ppo_seed{seed}.json").is_file():
                jobs.append((f"{name}/{seed}", (env_id, seed, steps, str(out), lever)))
    t0 = time.perf_counter()
    failures = {}
    for key, meta in executor.map(_train_job, jobs):
        if isinstance(meta, (Lost, str)):
            failures[key] = meta.message if isinstance(meta, Lost) else meta
    specs, metas = [], {}
    for name, _, _ in VARIANTS:
        for seed in seeds:
            path = runs / slug(name) / f"ppo_seed{seed}.zip"
            if path.is_file():
                metas[(name, seed)] = json.loads(path.with_suffix(".json").read_text())
                specs.append(Variant("ppo", options=(("model_path", str(path)),), label=f"{name} | {seed}"))
    config = EvalConfig(envs=(env_id,), references=FAMILIES, seeds=EVAL_SEEDS, variants=tuple(specs))
    rows = evaluate(config, runs / "eval", agents.make, executor=executor, accept_changed_code=accept_changed_code)
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    offsets: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        name = r["variant"].split(" | ")[0]  # the spec's label
        value = float(r[quality_column(r["reference"])]) if not r["failed"] else math.nan
        scores[(name, r["reference"])].append(value)
        if r["reference"] == "step":
            offs = [float(r[c]) for c in r if c.startswith("steady_offset_pct_") and r[c] not in ("", "nan")]
            offsets[name].append(max(offs) if offs else math.nan)
    table = []
    for name, what, lever in VARIANTS:
        ms = [metas[(name, s)] for s in seeds if (name, s) in metas]
        table.append(
            {
                "variant": name,
                "change": what,
                "lever": {k: list(v) if isinstance(v, tuple) else v for k, v in lever.items()},
                "trained_seeds": [m["seed"] for m in ms],
                "validation_score": [m["chosen_score"] for m in ms],
                "train_wall_s": [m["train_wall_s"] for m in ms],
                "nrmse_mean": {
                    f: float(np.mean(scores[(name, f)])) if scores[(name, f)] else math.nan for f in FAMILIES
                },
                "step_offset_pct": float(np.mean(offsets[name])) if offsets[name] else math.nan,
                "failures": {k: v for k, v in failures.items() if k.startswith(name + "/")},
            }
        )
    return {
        "env_id": env_id,
        "steps": steps,
        "seeds": list(seeds),
        "eval_seeds": list(EVAL_SEEDS),
        "families": list(FAMILIES),
        "wall_s": time.perf_counter() - t0,
        "table": table,
    }


def markdown(data: dict[str, Any], command: str, provenance: str) -> str:
    base = data["table"][0]
    lines = [
        f"# RL ablation: the training objective's levers ({data['env_id'].split('/')[-1]})",
        "",
        f"Generated by `{command}`; {provenance}.",
        "",
        f"PPO, {data['steps'] / 1e6:.1f}M steps per model, training seeds {data['seeds']} (every variant the "
        f"same seeds and budget), evaluated on the seeded families with evaluation seeds 0-9 "
        f"({len(data['seeds']) * 10} episodes per family and variant). nRMSE (RMSE on steps): worst output "
        "after 0.5 s, mean over training seeds x episodes (lower is better); ratio: variant / search best, "
        "geometric mean over the four families; validation: the chosen checkpoint's score (RMSE / PID's on "
        "held-out validation episodes, mean over seeds).",
        "",
        "| variant | change | " + " | ".join(data["families"]) + " | ratio | step offset [%] | validation | "
        "train [min] |",
        "|---" * (len(data["families"]) + 6) + "|",
    ]
    for row in data["table"]:
        ratio = math.exp(np.mean([math.log(row["nrmse_mean"][f] / base["nrmse_mean"][f]) for f in data["families"]]))
        vals = " | ".join(f"{row['nrmse_mean'][f]:.4f}" for f in data["families"])
        val = np.mean(row["validation_score"]) if row["validation_score"] else math.nan
        wall = np.mean(row["train_wall_s"]) / 60 if row["train_wall_s"] else math.nan
        fails = f" (failed: {row['failures']})" if row["failures"] else ""
        lines.append(
            f"| {row['variant']} | {row['change']}{fails} | {vals} | {ratio:.2f} | "
            f"{row['step_offset_pct']:.2f} | {val:.3f} | {wall:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from experiments.pages import add_accept_argument, code_note
    from nmpc_gym.evaluation.provenance import git_commit, versions

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="nmpc_gym/TwoLinkArm-v0")
    p.add_argument("--steps", type=int, default=1_500_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--runs", type=Path, default=Path("runs/rl_ablation"))
    p.add_argument("--docs", type=Path, default=Path("docs"))
    add_accept_argument(p)
    args = p.parse_args(argv)
    info = git_commit()
    data = run(args.env, args.steps, tuple(args.seeds), args.runs, args.workers, args.accept_changed_code)
    data["git"], data["versions"] = info, versions()
    command = (
        f"python -m experiments.rl.ablation --env {args.env} --steps {args.steps} --seeds "
        f"{' '.join(map(str, args.seeds))} --workers {args.workers}"
    )
    commit = f"commit `{str(info.get('commit'))[:10]}`" + (" + uncommitted changes" if info.get("dirty") else "")
    args.docs.mkdir(parents=True, exist_ok=True)
    (args.docs / "rl_ablation.json").write_text(json.dumps(data, indent=1, default=float))
    train_min = sum(sum(r["train_wall_s"]) for r in data["table"]) / 60
    (args.docs / "rl_ablation.md").write_text(
        markdown(
            data,
            command,
            f"{commit}; training {train_min:.0f} min of "
            "one core in all (two side by side), evaluation "
            f"{data['wall_s'] / 60:.0f} min in the last invocation"
            + (f". {note}".rstrip(".") if (note := code_note([args.runs / "eval"])) else ""),
        )
    )
    print(f"wrote {args.docs / 'rl_ablation.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
