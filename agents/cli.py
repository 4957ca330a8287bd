"""Command lines composing the harness (nmpc_gym.evaluation) with the agents; see scripts/."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import nmpc_gym
from agents import AGENT_NAMES, is_model_based, make
from nmpc_gym.evaluation.report import read_rows, summary_markdown, write_figures
from nmpc_gym.evaluation.runner import EvalConfig, RunDirectoryError, evaluate, specs

DEFAULT_AGENTS = ("nmpc", "pidnmpc", "snmpc", "pid", "dmc", "gnmpc", "rti", "sac")
DEFAULT_REFERENCES = ("step", "sine", "irregular")
DEFAULT_SEEDS = (0, 1, 2, 3, 4)


def evaluate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nmpc-gym-evaluate",
        description="Evaluate agents on nmpc_gym envs: metrics.csv, episodes/*.npz, summary.md, figures/ and "
                    "run.json in --out. Rerunning the same command resumes an interrupted run.")
    p.add_argument("--envs", nargs="+", default=list(nmpc_gym.ENV_IDS), help="env ids (default: all three)")
    p.add_argument("--agents", nargs="+", default=list(DEFAULT_AGENTS), help=f"agents, from {list(AGENT_NAMES)}")
    p.add_argument("--references", nargs="+", default=list(DEFAULT_REFERENCES), help="reference names")
    p.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS), help="episode seeds")
    p.add_argument("--mismatch", nargs="+", type=float, default=[1.0],
                   help="factors on the model's mismatch parameter (pendulum m, Van der Pol mu, arm m2); each "
                        "model-based agent is run once per factor (default 1.0: perfect model)")
    p.add_argument("--disturbance", type=float, default=0.0, help="constant input disturbance on the plant")
    p.add_argument("--noise", type=float, default=0.0, help="std of the measurement noise on the state")
    p.add_argument("--duration", type=float, default=None, help="episode length [s] (default: the env's, 6 s)")
    p.add_argument("--latency", default="0", help="'0' (default), 'fixed:T' (each input applied T seconds after "
                   "its measurement) or 'measured' (after the agent's act() time; not bit-reproducible)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--out", type=Path, default=Path("runs/evaluate"), help="run directory (default runs/evaluate)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return p


def training_costs(config: EvalConfig) -> dict[tuple[str, str], str]:
    """{(agent label, env): "N steps, S s on this machine"} for the RL agents of a run (from model metadata)."""
    from agents.rl import ALGOS, default_model_path, read_metadata, training_cost

    out = {}
    for spec in config.agents:
        if spec.agent not in ALGOS:
            continue
        for env_id in config.envs:
            path = dict(spec.options).get("model_path") or default_model_path(spec.agent, env_id)
            try:
                meta = read_metadata(Path(path))
            except (ValueError, OSError):
                continue
            out[(spec.name, env_id)] = training_cost(meta)
    return out


def evaluate_main(argv: list[str] | None = None) -> int:
    args = evaluate_parser().parse_args(argv)
    unknown = [a for a in args.agents if a not in AGENT_NAMES]
    if unknown:
        print(f"error: unknown agent(s) {unknown}; valid: {list(AGENT_NAMES)}", file=sys.stderr)
        return 2
    config = EvalConfig(envs=tuple(args.envs), references=tuple(args.references), seeds=tuple(args.seeds),
                        agents=specs(args.agents, is_model_based, args.mismatch, args.disturbance, args.noise),
                        duration=args.duration, latency=args.latency)
    try:
        n = len(config.jobs())
        from nmpc_gym.evaluation.runner import validate

        validate(config, make)
    except (ValueError, ImportError) as exc:  # ImportError: an agent's optional extra is not installed
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="episodes", unit="ep", file=sys.stderr)
    except ImportError:  # pragma: no cover - tqdm comes with the rl extra
        bar = None
    failed = []

    def progress(row: dict) -> None:
        if row.get("failed") is True:
            failed.append(row)
        if bar is not None:
            bar.update(1)

    t0 = time.perf_counter()
    try:
        rows = evaluate(config, args.out, make, workers=args.workers, progress=progress)
    except (ValueError, RunDirectoryError) as exc:
        if bar is not None:
            bar.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    summary = summary_markdown(read_rows(args.out), training_costs(config))
    (args.out / "summary.md").write_text(summary)
    figures = [] if args.no_figures else write_figures(args.out, read_rows(args.out))
    print(summary)
    for row in failed:
        print(f"FAILED {row['agent']} on {row['env']} {row['reference']} seed {row['seed']}: {row['error']}")
    print(f"{len(rows)} episodes in {args.out}/ ({n} in the matrix, {wall:.1f} s this run, "
          f"{args.workers} worker(s)); summary: {args.out / 'summary.md'}"
          + (f"; figures: {args.out / 'figures'}/" if figures else ""))
    return 0


def train_parser() -> argparse.ArgumentParser:
    from agents.rl import ALGOS, DEFAULT_STEPS

    p = argparse.ArgumentParser(prog="nmpc-gym-train", description="Train an SB3 agent on an nmpc_gym env.")
    p.add_argument("--env", required=True, help=f"env id, one of {list(nmpc_gym.ENV_IDS)}")
    p.add_argument("--algo", default="sac", help=f"algorithm, one of {list(ALGOS)} (default sac)")
    p.add_argument("--steps", type=int, default=None, help=f"environment steps (default {DEFAULT_STEPS})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=1, help="parallel training envs (default 1)")
    p.add_argument("--eval-freq", type=int, default=10000, help="steps between validations (default 10000)")
    p.add_argument("--checkpoint-freq", type=int, default=50000, help="steps between checkpoints (default 50000)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest for small MLPs)")
    p.add_argument("--tensorboard", type=Path, default=None, help="TensorBoard log directory (needs tensorboard)")
    p.add_argument("--out", type=Path, default=Path("runs/train"), help="output directory (default runs/train)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def train_main(argv: list[str] | None = None) -> int:
    from agents.rl import learning_curve_figure, train

    args = train_parser().parse_args(argv)
    try:
        meta = train(args.env, algo=args.algo, steps=args.steps, seed=args.seed, n_envs=args.n_envs, out=args.out,
                     eval_freq=args.eval_freq, checkpoint_freq=args.checkpoint_freq, tensorboard=args.tensorboard,
                     progress_bar=not args.no_progress, threads=args.threads)
    except (ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fig = learning_curve_figure([Path(meta["model_path"])], args.out / f"{Path(meta['model_path']).stem}_curve.png")
    print(f"{meta['algo']} on {meta['env_id']}: {meta['steps']} steps in {meta['train_wall_s']:.0f} s "
          f"({meta['steps_per_s']:.0f} steps/s){' (interrupted)' if meta['interrupted'] else ''}; "
          f"model {meta['model_path']}; learning curve {fig}")
    return 0
