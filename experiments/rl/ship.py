"""Train the shipped PPO models (``make rl-models``): per plant ``ppo`` on training seeds 0, 1, 2 (seed 0 is
the shipped ``agents/models/ppo_<Env>.zip``, seeds 1 and 2 go to ``agents/models/seeds`` for the across-seed
statistics), ``ppo_residual`` (a correction of PID) and ``ppo_dr`` (``agents.rl.config.DR_LEVERS``: a constant
input disturbance drawn per episode and a 4-period error/input history), all with the shipped configuration
(``agents.rl.config.SHIPPED["ppo"]``, its budget and validation frequency included). The legacy ``VanDerPol-v0``
keeps its ``ppo_dr`` of before (``LEGACY``: the mismatch field in 1 +- 0.3); it is not retrained. The trainings
run side by side on the executor (local processes or Ray), one torch thread each.

    python -m experiments.rl.ship [--envs ID ...] [--steps N] [--workers 2] [--executor local|ray] [--runs DIR]

Finished models in ``--runs`` are not trained again (rerunning after an interruption trains only the missing
ones, each from scratch); the models and their metadata are copied into ``agents/models`` at the end.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any

SEEDS = (0, 1, 2)
LEGACY = ("nmpc_gym/VanDerPol-v0",)  # envs whose ppo_dr predates DR_LEVERS


def shipped_models(envs: tuple[str, ...], steps: int | None, runs: Path) -> list[tuple[str, dict[str, Any]]]:
    """(model stem, train() arguments) of every shipped model, trained into ``runs``: ``SHIPPED["ppo"]`` with
    the seed, residual or randomisation replaced (and the budget, if ``steps`` is given)."""
    from dataclasses import replace

    from agents.rl.config import DR_LEVERS, SHIPPED
    from agents.rl.policy import model_stem
    from agents.rl.residual import Residual
    from agents.rl.training import randomize_plant

    base = SHIPPED["ppo"] if steps is None else replace(SHIPPED["ppo"], steps=steps)
    out = []
    for env in envs:
        dr = replace(base, randomize=randomize_plant(env)) if env in LEGACY else replace(base, **DR_LEVERS)
        variants = [(model_stem("ppo", env) + (f"_seed{s}" if s else ""), replace(base, seed=s)) for s in SEEDS]
        variants += [
            (model_stem("ppo_residual", env), replace(base, residual=Residual())),
            (model_stem("ppo_dr", env), dr),
        ]
        out += [(stem, {"env_id": env, "config": config, "name": stem, "out": runs}) for stem, config in variants]
    return out


def _train(kwargs: dict[str, Any]) -> dict[str, Any] | str:
    from agents.rl.training import train

    kwargs = dict(kwargs)
    try:
        return train(kwargs.pop("env_id"), kwargs.pop("config"), **kwargs)
    except Exception as exc:  # report it, keep the other trainings
        return f"{type(exc).__name__}: {exc}"


def adopt_models(sources: list[Path], wanted: list[tuple[str, Any, Path]]) -> list[Path]:
    """Take models trained elsewhere (``<name>.json`` + ``.zip`` anywhere under ``sources``) whose env and stored
    config are exactly those of one of ``wanted``'s (env id, TrainConfig, path): copied to its path (the metadata's
    "name" set to its stem) unless that exists, so that it is not trained again. Returns the copies."""
    import json

    from agents.rl.config import TrainConfig

    def key(env_id: str, config: TrainConfig) -> tuple[str, str]:
        return env_id, json.dumps(config.to_json(), sort_keys=True)

    targets = {key(env, config): path for env, config, path in wanted}
    copied = []
    for path in sorted(p for src in sources for p in Path(src).rglob("*.json")):
        meta = json.loads(path.read_text())
        if not {"algo", "env_id"} <= set(meta) or not path.with_suffix(".zip").is_file():
            continue  # not a model's metadata
        dest = targets.get(key(meta["env_id"], TrainConfig.from_metadata(meta)))  # stored, or legacy_config's
        if dest is None or dest.with_suffix(".json").is_file() or dest.resolve() == path.with_suffix(".zip").resolve():
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(path.with_suffix(".zip"), dest.with_suffix(".zip"))
        dest.with_suffix(".json").write_text(json.dumps({**meta, "name": dest.stem}, indent=2))
        copied.append(dest)
    return copied


def adopt(sources: list[Path], models: list[tuple[str, dict[str, Any]]], runs: Path) -> list[str]:
    """``adopt_models`` for the shipped models (into ``runs``, under their stems); returns the adopted stems."""
    wanted = [(kw["env_id"], kw["config"], Path(runs) / f"{stem}.zip") for stem, kw in models]
    return [p.stem for p in adopt_models(sources, wanted)]


def trained(meta_path: Path, kw: dict[str, Any]) -> bool:
    """Whether ``meta_path`` is a finished training of exactly this env and config (a model of an earlier config
    under the same stem is trained again, not installed)."""
    import json

    from agents.rl.config import TrainConfig

    if not meta_path.is_file():
        return False
    meta = json.loads(meta_path.read_text())
    return bool(meta.get("env_id") == kw["env_id"] and TrainConfig.from_metadata(meta) == kw["config"])


def install(runs: Path, stems: list[str], models: Path) -> list[Path]:
    """Copy trained models (zip + json) into ``models`` (seed k > 0 into ``models/seeds``)."""
    copied = []
    for stem in stems:
        dest = models / "seeds" if "_seed" in stem else models
        dest.mkdir(parents=True, exist_ok=True)
        for ext in (".zip", ".json"):
            src = runs / f"{stem}{ext}"
            if src.is_file():
                shutil.copy(src, dest / src.name)
                copied.append(dest / src.name)
    return copied


def main(argv: list[str] | None = None) -> int:
    import nmpc_gym
    from agents.rl.policy import MODEL_DIR
    from nmpc_gym.evaluation.executors import Lost, make_executor

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(nmpc_gym.ENV_IDS))
    p.add_argument("--steps", type=int, default=None, help="the budget (default: the shipped config's, 2M)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--executor", default="local")
    p.add_argument("--runs", type=Path, default=Path("runs/rl_models"))
    p.add_argument("--models", type=Path, default=MODEL_DIR)
    p.add_argument(
        "--adopt",
        type=Path,
        nargs="+",
        default=[],
        help="directories of models trained elsewhere: one with exactly a shipped model's env and config is taken "
        "as that model instead of training it (e.g. runs/rl_offnominal/models)",
    )
    args = p.parse_args(argv)
    args.runs.mkdir(parents=True, exist_ok=True)
    models = shipped_models(tuple(args.envs), args.steps, args.runs)
    for stem in adopt(args.adopt, models, args.runs):
        print(f"adopted {stem}")
    todo = [(stem, kw) for stem, kw in models if not trained(args.runs / f"{stem}.json", kw)]
    failed = False
    for stem, meta in make_executor(args.executor, args.workers).map(_train, todo):
        if isinstance(meta, (Lost, str)):
            print(f"FAILED {stem}: {meta.message if isinstance(meta, Lost) else meta}", file=sys.stderr)
            failed = True
        else:
            print(
                f"{stem}: {meta['steps']} steps in {meta['train_wall_s']:.0f} s ({meta['steps_per_s']:.0f} "
                f"steps/s), validation {meta['chosen_score']:.3f} at {meta['chosen_step']}",
                flush=True,
            )
    for path in install(args.runs, [stem for stem, _ in models], args.models):
        print(f"installed {path}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
