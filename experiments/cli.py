"""Command lines composing the harness (nmpc_gym.evaluation) with the agents; see scripts/."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nmpc_gym
from agents import AGENT_NAMES, is_model_based, make
from nmpc_gym.evaluation.report import read_rows, summary_markdown, write_figures
from nmpc_gym.evaluation.spec import EvalConfig
from nmpc_gym.evaluation.study import Study, Sweep
from nmpc_gym.evaluation.runner import evaluate, validate, variants
from nmpc_gym.evaluation.run_directory import RunDirectory, RunDirectoryError, check_run_code

# sac is an option, not a default: 240k steps of it track 40-60x worse than nMPC (docs/results.md, RL section)
DEFAULT_AGENTS = ("nmpc", "pidnmpc", "snmpc", "pid", "dmc", "gnmpc", "rti", "ppo")
DEFAULT_REFERENCES = ("step", "sine", "irregular")
DEFAULT_SEEDS = (0, 1, 2, 3, 4)


def evaluate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nmpc-gym-evaluate",
        description="Evaluate agents on nmpc_gym envs: metrics.csv, episodes/*.npz, summary.md, figures/ and "
        "run.json in --out. Rerunning the same command resumes an interrupted run.",
    )
    p.add_argument("--envs", nargs="+", default=list(nmpc_gym.ENV_IDS), help="env ids (default: all three)")
    p.add_argument("--agents", nargs="+", default=list(DEFAULT_AGENTS), help=f"agents, from {list(AGENT_NAMES)}")
    p.add_argument("--references", nargs="+", default=list(DEFAULT_REFERENCES), help="reference names")
    p.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS), help="episode seeds")
    p.add_argument(
        "--mismatch",
        nargs="+",
        type=float,
        default=[1.0],
        help="factors on the model's mismatch parameter (pendulum m, Van der Pol mu, arm m2); each "
        "model-based agent is run once per factor (default 1.0: perfect model)",
    )
    p.add_argument("--disturbance", type=float, default=0.0, help="constant input disturbance on the plant")
    p.add_argument("--noise", type=float, default=0.0, help="std of the measurement noise on the state")
    p.add_argument("--duration", type=float, default=None, help="episode length [s] (default: the env's, 6 s)")
    p.add_argument(
        "--latency",
        type=latency_seconds,
        default=0.0,
        metavar="SECONDS",
        help="each input is applied this many seconds after its measurement (default 0)",
    )
    p.add_argument(
        "--measured-latency",
        action="store_true",
        help="apply each input after the agent's measured act() time instead (not bit-reproducible)",
    )
    add_execution_arguments(p, "runs/evaluate")
    return p


def latency_seconds(text: str) -> float:
    """``--latency``: a number of seconds (``check_latency`` bounds it)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--latency takes a number of seconds (e.g. 0.003; --measured-latency for the act() time), got {text!r}"
        ) from None


def add_import_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--import",
        dest="imports",
        nargs="+",
        default=[],
        metavar="MODULE",
        help="modules to import first, e.g. the one that registers your own plant's env "
        "(nmpc_gym.register_plant_env); the local executor's workers inherit the registration",
    )


def import_modules(names: list[str]) -> None:
    """Import the ``--import`` modules (ValueError naming the module that cannot be imported)."""
    import importlib

    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ValueError(f"--import {name}: {exc} (is its directory on PYTHONPATH?)") from None


def add_execution_arguments(p: argparse.ArgumentParser, out: str) -> None:
    add_import_argument(p)
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="worker processes of the local executor, or the CPUs of a local Ray cluster (default 2)",
    )
    p.add_argument(
        "--executor", default="local", help="'local' (default: a process pool, needs nothing) or 'ray' (the ray extra)"
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="address of an existing Ray cluster (e.g. 'auto' or "
        "'ray://head:10001'); without it --executor ray starts a local one",
    )
    p.add_argument("--out", type=Path, default=Path(out), help=f"run directory (default {out})")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--accept-changed-code",
        action="store_true",
        help="resume --out although other code than this checkout's made it (its run.json code fingerprint "
        "differs, or it has none): its episodes are kept as they are and summary.md lists the differing files; "
        "without it such a directory is refused",
    )


def executor_of(args: Execution | argparse.Namespace) -> Any:
    from nmpc_gym.evaluation.executors import EXECUTORS, make_executor

    if args.executor not in EXECUTORS:
        raise ValueError(f"unknown executor {args.executor!r}; valid: {list(EXECUTORS)}")
    if args.ray_address and args.executor != "ray":
        raise ValueError("--ray-address needs --executor ray")
    if not isinstance(args.workers, int) or args.workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {args.workers!r}")
    return make_executor(args.executor, args.workers, args.ray_address)


class Progress:
    """A tqdm bar over the episodes (when tqdm is installed) that also collects the failed rows."""

    def __init__(self, total: int) -> None:
        self.failed: list[dict] = []
        try:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="episodes", unit="ep", file=sys.stderr)
        except ImportError:  # pragma: no cover - tqdm comes with the rl extra
            self.bar = None

    def __call__(self, row: dict) -> None:
        if row.get("failed"):
            self.failed.append(row)
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def training_costs(config: EvalConfig) -> dict[tuple[str, str], str]:
    """{(agent label, env): "N steps, S s on this machine"} for the RL agents of a run (from model metadata)."""
    from agents.rl import RL_AGENTS, default_model_path, read_metadata, training_cost

    out = {}
    for spec in config.variants:
        if spec.agent not in RL_AGENTS:
            continue
        for env_id in config.envs:
            path = dict(spec.options).get("model_path") or default_model_path(spec.agent, env_id)
            try:
                meta = read_metadata(Path(path))
            except (ValueError, OSError):
                continue
            out[(spec.name, env_id)] = training_cost(meta)
    return out


def _run(
    config: EvalConfig, args: Execution | argparse.Namespace, before: Callable[[], None] | None = None
) -> tuple[list[dict], Progress, float] | None:
    """Validate, call ``before`` (if given), then run (or resume) the matrix in ``args.out`` on the chosen
    executor; None after an error (printed)."""
    try:
        RunDirectory.check_free(args.out)  # a directory in use refuses at once, before the agents are built
        validate(config, make)
        executor = executor_of(args)
        if before is not None:
            before()
    except (ValueError, ImportError, RunDirectoryError) as exc:  # ImportError: an optional extra is not installed
        print(f"error: {exc}", file=sys.stderr)
        return None
    progress = Progress(len(config.jobs()))
    t0 = time.perf_counter()
    try:
        rows = evaluate(
            config,
            args.out,
            make,
            executor=executor,
            progress=progress,
            validated=True,
            accept_changed_code=args.accept_changed_code,
        )
    except (ValueError, RunDirectoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    finally:
        progress.close()
    wall = time.perf_counter() - t0
    for row in progress.failed:
        print(f"FAILED {row['variant']} on {row['env']} {row['reference']} seed {row['seed']}: {row['error']}")
    print(
        f"{len(rows)} episodes in {args.out}/ ({len(config.jobs())} in the matrix, {wall:.1f} s this run, "
        f"executor {args.executor}, {args.workers} worker(s))"
    )
    return rows, progress, wall


def changed_code_note(out: Path) -> str:
    """A closing paragraph for the reports of the run directory ``out`` when other code than the running code's
    made it (accepted with ``--accept-changed-code``), naming the files that differ; "" otherwise."""
    changes = check_run_code(out, accept_changed_code=True)
    if not changes:
        return ""
    return (
        f"\n**Made in part by other code than this checkout's** (resumed with --accept-changed-code): "
        f"{changes.describe()}.\n"
    )


def evaluate_main(argv: list[str] | None = None) -> int:
    args = evaluate_parser().parse_args(argv)
    unknown = [a for a in args.agents if a not in AGENT_NAMES]
    try:
        import_modules(args.imports)
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown}; valid: {list(AGENT_NAMES)}")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        config = EvalConfig(
            envs=tuple(args.envs),
            references=tuple(args.references),
            seeds=tuple(args.seeds),
            variants=variants(args.agents, is_model_based, args.mismatch, args.disturbance, args.noise),
            duration=args.duration,
            latency=args.latency,
            measured_latency=args.measured_latency,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if _run(config, args) is None:
        return 2
    rows, training = read_rows(args.out), training_costs(config)
    (args.out / "summary.md").write_text(summary_markdown(rows, training))  # first: figures may fail
    figures = [] if args.no_figures else write_figures(args.out, rows)
    summary = summary_markdown(rows, training, [str(f.relative_to(args.out)) for f in figures])
    summary += changed_code_note(args.out)
    (args.out / "summary.md").write_text(summary)
    print(summary)
    print(f"summary: {args.out / 'summary.md'}" + (f"; figures: {args.out / 'figures'}/" if figures else ""))
    return 0


def sweep_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nmpc-gym-sweep",
        description="Run a study: the evaluation matrix crossed with swept variables (one at a time), each "
        "point a full set of seeds. Writes the run directory of evaluate plus study.toml (enough to "
        "rerun it), sweeps.md, sweeps.json and sweeps/*.png. Rerunning resumes.",
    )
    p.add_argument(
        "--study", type=Path, default=None, help="a study file (TOML); the options below then must not be given"
    )
    p.add_argument("--envs", nargs="+", default=None, help="env ids (default: all three)")
    p.add_argument("--agents", nargs="+", default=None, help=f"agents (default {list(SWEEP_AGENTS)})")
    p.add_argument("--references", nargs="+", default=None, help=f"references (default {list(DEFAULT_REFERENCES)})")
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="seeds (default 0 1 2 3 4)")
    p.add_argument(
        "--sweep",
        nargs="+",
        default=None,
        metavar="VAR=VALUES",
        help="swept variables: mismatch=0.5:2:7 (the plant's mismatch field), m2=0.5:2:7 or "
        "mismatch.m2=... (a model field), plant.m2=0.7,1,1.3 (the true plant), "
        "dt=0.02,0.01,0.005, noise=0,0.01, disturbance=0,2, latency=0,0.005; lo:hi:n is "
        "geometric for factors, linear otherwise",
    )
    p.add_argument("--duration", type=float, default=None, help="episode length [s] (default the env's)")
    p.add_argument("--metric", default=None, help="metrics.csv column to sweep (default nrmse_worst)")
    add_execution_arguments(p, "runs/sweep")
    return p


SWEEP_AGENTS = ("nmpc", "snmpc", "pidnmpc", "gnmpc", "rti", "pid", "ppo")


def study_of(args: argparse.Namespace) -> Study:
    matrix = {k: getattr(args, k) for k in ("envs", "agents", "references", "seeds", "sweep", "duration", "metric")}
    if args.study is not None:
        given = sorted(k for k, v in matrix.items() if v is not None)
        if given:
            raise ValueError(f"--study describes the whole study; do not also give {['--' + k for k in given]}")
        return Study.from_toml(args.study)
    if not args.sweep:
        raise ValueError("give --study FILE or at least one --sweep VAR=VALUES")
    return Study(
        envs=tuple(args.envs or nmpc_gym.ENV_IDS),
        agents=tuple(args.agents or SWEEP_AGENTS),
        references=tuple(args.references or DEFAULT_REFERENCES),
        seeds=tuple(args.seeds or DEFAULT_SEEDS),
        sweeps=tuple(Sweep.parse(t) for t in args.sweep),
        duration=args.duration,
        metric=args.metric or "nrmse_worst",
    )


@dataclass(frozen=True)
class Execution:
    """Where and how a run goes, as the CLI's execution arguments give it (``add_execution_arguments``)."""

    out: Path
    workers: int = 2
    executor: str = "local"
    ray_address: str | None = None
    no_figures: bool = False
    accept_changed_code: bool = False


def sweep_main(argv: list[str] | None = None) -> int:
    args = sweep_parser().parse_args(argv)
    try:
        import_modules(args.imports)
        study = study_of(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return run_study(study, args)


def same_study(saved: Path, study: Study) -> bool:
    """``saved`` (a run directory's study.toml) describes ``study``."""
    try:
        return Study.from_toml(saved) == study
    except ValueError:
        return False


def run_study(study: Study, run: Execution | argparse.Namespace) -> int:
    """Run (or resume) ``study`` into ``run.out`` and write its report there; the exit code (0: done)."""
    import agents
    from nmpc_gym.evaluation.study_report import sweep_report

    try:
        unknown = [a for a in study.agents if a not in AGENT_NAMES]
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown}; valid: {list(AGENT_NAMES)}")
        config = study.config(agents)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(run.out)
    saved = out / "study.toml"
    if saved.is_file() and not same_study(saved, study):
        print(
            f"error: {out} holds another study ({saved}); rerun it with --study {saved}, or choose another --out",
            file=sys.stderr,
        )
        return 2

    def save_study() -> None:  # a fresh, validated run: the study file goes first
        if not saved.exists() and not (out / "run.json").exists():
            out.mkdir(parents=True, exist_ok=True)
            saved.write_text(study.to_toml())

    if _run(config, run, before=save_study) is None:
        return 2
    rows = read_rows(out)
    text, data = sweep_report(out, study, rows, agents, figures=not run.no_figures)
    text += changed_code_note(out)
    (out / "sweeps.md").write_text(text)
    (out / "sweeps.json").write_text(json.dumps(data, indent=1, default=float))
    (out / "summary.md").write_text(summary_markdown(rows, training_costs(config)) + changed_code_note(out))
    print(text)
    print(f"study: {saved}; sweeps: {out / 'sweeps.md'}" + ("" if run.no_figures else f"; figures: {out / 'sweeps'}/"))
    return 0


def train_parser() -> argparse.ArgumentParser:
    from agents.rl import ALGOS, SHIPPED

    ppo = SHIPPED["ppo"]
    p = argparse.ArgumentParser(
        prog="nmpc-gym-train",
        description="Train an SB3 agent on an nmpc_gym env: the shipped config of --algo "
        "(agents.rl.config.SHIPPED), each option below replacing one of its fields.",
    )
    p.add_argument(
        "--env", default=None, help=f"env id, one of {list(nmpc_gym.ENV_IDS)} or an own plant's (with --import)"
    )
    add_import_argument(p)
    p.add_argument("--algo", default=None, help=f"algorithm, one of {list(ALGOS)} (default ppo)")
    p.add_argument(
        "--from-model",
        type=Path,
        default=None,
        metavar="MODEL",
        help="start from the config in a model's metadata instead (retrain it; --env defaults to its env)",
    )
    _add_config_arguments(p, ppo)
    _add_run_arguments(p)
    return p


def _add_config_arguments(p: argparse.ArgumentParser, ppo: Any) -> None:
    """The options that replace fields of the config (``TrainConfig``; ``ppo``: the shipped PPO, for the help)."""
    _add_budget_arguments(p, ppo)
    _add_policy_arguments(p)
    _add_schedule_arguments(p, ppo)


def _add_budget_arguments(p: argparse.ArgumentParser, ppo: Any) -> None:
    """The config's steps, seeds and envs, its reward and learning rate."""
    p.add_argument(
        "--steps", type=int, default=None, help=f"environment steps (default: the config's; ppo {ppo.steps})"
    )
    p.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=None,
        help="training seeds (default: the config's, 0); several seeds write <agent>_<Env>_seed<k>.zip each and "
        "run on the executor",
    )
    p.add_argument("--n-envs", type=int, default=None, help=f"parallel training envs (ppo {ppo.n_envs}, sac/td3 1)")
    p.add_argument(
        "--vec-env",
        default=None,
        help="'native' (the default: the n envs are one compiled batch, nmpc_gym.envs.vector) or 'dummy' (SB3's "
        "DummyVecEnv over single envs; with ppo add --no-tolerance)",
    )
    p.add_argument(
        "--reward",
        default=None,
        help="training reward: 'env' (the env's stage cost) or 'rate' (the input rate penalised instead of the "
        "input size); ppo 'rate', sac/td3 'env'",
    )
    p.add_argument("--learning-rate", type=float, default=None, help="replace the hyperparameters' learning rate")


def _add_policy_arguments(p: argparse.ArgumentParser) -> None:
    """What the policy is (a residual, incremental) and sees (history, preview, normalisation), and the envs it
    trains on (plant and disturbance randomisation)."""
    p.add_argument(
        "--residual",
        default=None,
        help="train a bounded correction of a base controller: 'pid' (writes <algo>_residual_<Env>)",
    )
    p.add_argument(
        "--residual-scale", type=float, default=None, help="the residual's bound, a fraction of the input limits (0.3)"
    )
    p.add_argument(
        "--randomize",
        nargs="?",
        const=0.3,
        default=None,
        type=float,
        metavar="FRACTION",
        help="domain randomisation: the true plant's mismatch field drawn uniformly in 1 +- FRACTION "
        "per episode (default 0.3; writes <algo>_dr_<Env>)",
    )
    p.add_argument(
        "--randomize-others",
        type=float,
        default=None,
        metavar="FRACTION",
        help="with --randomize: every other physical field of the true plant drawn in 1 +- FRACTION (ppo_dr: "
        "--randomize 0.4 --randomize-others 0.1)",
    )
    p.add_argument(
        "--disturbance",
        type=float,
        default=None,
        metavar="FRACTION",
        help="disturbance randomisation: a constant input disturbance drawn per episode in +- FRACTION x the "
        "input limit (the env's disturbance_range)",
    )
    p.add_argument(
        "--history",
        type=int,
        default=None,
        help="the errors and inputs of this many past periods in the features (frame stacking; default 0)",
    )
    p.add_argument(
        "--increment",
        type=float,
        default=None,
        help="incremental actions: the policy outputs its action's change per step, times this",
    )
    p.add_argument(
        "--preview-steps",
        type=int,
        nargs="+",
        default=None,
        help="look-ahead samples of the error features (0 1 2 4 8 16 32)",
    )
    p.add_argument(
        "--normalize", action="store_true", help="normalise observations (VecNormalize; saved with the model)"
    )


def _add_schedule_arguments(p: argparse.ArgumentParser, ppo: Any) -> None:
    """The tolerance and rate rewards, the learning-rate schedule, the update ratio, validations and checkpoints."""
    p.add_argument(
        "--tolerance",
        type=float,
        nargs=2,
        default=None,
        metavar=("START", "END"),
        help=f"the tolerance reward, its width annealed from START to END error scales (native only; ppo "
        f"{' '.join(map(str, ppo.tolerance or ()))}, sac/td3 none)",
    )
    p.add_argument("--no-tolerance", action="store_true", help="no tolerance reward (also for ppo)")
    p.add_argument(
        "--rate-weight", type=float, default=None, help=f"the input-rate weight of --reward rate ({ppo.rate_weight})"
    )
    p.add_argument(
        "--lr-schedule", default=None, help="'constant' or 'linear' (decays to 0); ppo 'linear', sac/td3 'constant'"
    )
    p.add_argument("--utd", type=float, default=None, help="SAC/TD3 update-to-data ratio (gradient steps per env step)")
    p.add_argument(
        "--eval-freq", type=int, default=None, help=f"steps between validations (ppo {ppo.eval_freq}, sac/td3 10000)"
    )
    p.add_argument(
        "--checkpoint-freq",
        type=int,
        default=None,
        help=f"steps between checkpoints (ppo {ppo.checkpoint_freq}, sac/td3 50000)",
    )


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the run (not the config: they do not change the weights) and the executor."""
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest for small MLPs)")
    p.add_argument("--tensorboard", type=Path, default=None, help="TensorBoard log directory (needs tensorboard)")
    p.add_argument("--out", type=Path, default=Path("runs/train"), help="output directory (default runs/train)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="parallel training runs of the local executor, or the CPUs of a local Ray cluster (default 1)",
    )
    p.add_argument("--executor", default="local", help="'local' (default) or 'ray' (one task per seed)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (with --executor ray)")


def train_config(args: argparse.Namespace) -> tuple[str, Any]:
    """(env id, TrainConfig) of the parsed command line: the shipped config of ``--algo`` (or the one in
    ``--from-model``'s metadata) with the given options replacing its fields."""
    from dataclasses import replace

    from agents.rl import Residual, TrainConfig, randomize_plant, read_metadata, shipped_config

    env_id, base = args.env, None
    if args.from_model is not None:
        meta = read_metadata(args.from_model)
        base, env_id = TrainConfig.from_metadata(meta), args.env or meta["env_id"]
        if args.algo is not None and args.algo != base.algo:
            raise ValueError(f"--algo {args.algo} contradicts {args.from_model}, trained with {base.algo}")
    if env_id is None:
        raise ValueError("--env is required (or --from-model MODEL)")
    base = base or shipped_config(args.algo or "ppo")
    fields: dict[str, Any] = {
        name: getattr(args, name)
        for name in (
            "steps",
            "n_envs",
            "vec_env",
            "reward",
            "rate_weight",
            "lr_schedule",
            "utd",
            "increment",
            "disturbance",
            "history",
        )
        if getattr(args, name) is not None
    }
    fields.update(
        {k: v for k, v in (("eval_freq", args.eval_freq), ("checkpoint_freq", args.checkpoint_freq)) if v is not None}
    )
    if args.learning_rate is not None:
        fields["hyperparameters"] = {**base.hyperparameters, "learning_rate": args.learning_rate}
    if args.residual is not None:
        fields["residual"] = Residual(args.residual, *(() if args.residual_scale is None else (args.residual_scale,)))
    elif args.residual_scale is not None:
        raise ValueError("--residual-scale needs --residual")
    if args.randomize is not None:
        fields["randomize"] = randomize_plant(env_id, args.randomize, args.randomize_others or 0.0)
    elif args.randomize_others is not None:
        raise ValueError("--randomize-others needs --randomize")
    if args.preview_steps is not None:
        fields["preview_steps"] = tuple(args.preview_steps)
    if args.normalize:
        fields["normalize"] = True
    if args.no_tolerance and args.tolerance:
        raise ValueError("give --tolerance or --no-tolerance, not both")
    if args.no_tolerance or args.tolerance:
        fields["tolerance"] = tuple(args.tolerance) if args.tolerance else None
    return env_id, replace(base, **fields)


def train_main(argv: list[str] | None = None) -> int:
    import functools
    from dataclasses import replace

    from agents.rl import agent_name, learning_curve_figure, model_stem
    from nmpc_gym.evaluation.executors import Lost

    args = train_parser().parse_args(argv)
    try:
        import_modules(args.imports)
        env_id, config = train_config(args)
        seeds = args.seeds if args.seeds is not None else [config.seed]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"--seeds must be distinct (each writes its own model), got {seeds}")
        several = len(seeds) > 1
        executor = executor_of(args)
        stem = model_stem(agent_name(config.algo, config.residual, config.randomize, config.disturbance), env_id)
        jobs = [(f"{stem}_seed{s}" if several else stem, replace(config, seed=s)) for s in seeds]
        run = functools.partial(
            _train_seed,
            env_id,
            several=several,
            out=args.out,
            tensorboard=args.tensorboard,
            progress_bar=not args.no_progress and not several,
            threads=args.threads,
        )
        outcomes = list(executor.map(run, jobs))
    except (ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = False
    for name, meta in outcomes:
        if isinstance(meta, (Lost, str)):
            print(f"FAILED {name}: {meta.message if isinstance(meta, Lost) else meta}", file=sys.stderr)
            failed = True
            continue
        fig = learning_curve_figure([Path(meta["model_path"])], args.out / f"{Path(meta['model_path']).stem}_curve.png")
        print(
            f"{meta['algo']} on {meta['env_id']} (seed {meta['seed']}): {meta['steps']} steps in "
            f"{meta['train_wall_s']:.0f} s ({meta['steps_per_s']:.0f} steps/s)"
            f"{' (interrupted)' if meta['interrupted'] else ''}; validation score {meta['chosen_score']:.3f} at "
            f"{meta['chosen_step']} steps; model {meta['model_path']}; learning curve {fig}"
        )
    return 1 if failed else 0


def _train_seed(
    env_id: str,
    config: Any,
    *,
    several: bool,
    out: Path,
    tensorboard: Path | None,
    progress_bar: bool,
    threads: int,
) -> dict | str:
    """One training run (with several seeds, its model is ``<agent>_<Env>_seed<k>``); a failure is returned
    as its message, so the other seeds' results are kept."""
    from agents.rl import agent_name, model_stem, train

    agent = agent_name(config.algo, config.residual, config.randomize, config.disturbance)
    try:
        return train(
            env_id,
            config,
            out=out,
            name=f"{model_stem(agent, env_id)}_seed{config.seed}" if several else None,
            threads=threads,
            tensorboard=tensorboard,
            progress_bar=progress_bar,
        )
    except (ValueError, ImportError):
        raise
    except Exception as exc:  # e.g. a NaN in the networks: report it, keep the other seeds
        return f"{type(exc).__name__}: {exc}"
