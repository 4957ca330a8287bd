"""A recorded hyperparameter search for SAC or PPO with Optuna (the ``[tune]`` extra).

Each trial trains with ``training.train`` (``trial_config``: the shipped config of the algorithm with the trial's
hyperparameters and fields, no tolerance bonus) for a short budget and is scored by its best validation score
(geometric mean of RMSE / PID's RMSE on the validation episodes, lower is better). The study lives in an
SQLite file, so several processes (one torch thread each) can run trials of the same study side by side,
and an interrupted search resumes; ``report(storage)`` lists every trial.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from agents.rl.config import TrainConfig, shipped_config

SEARCH_SPACES: dict[str, dict[str, tuple]] = {
    "sac": {  # what matters for SAC on these tasks (rl-zoo3's SAC space, narrowed for 2 cores)
        "gamma": (0.95, 0.98, 0.99),
        "learning_rate": (3e-4, 3e-3),  # log-uniform
        "net_width": (64, 128, 256),  # two hidden layers
        "tau": (0.005, 0.02),
        "target_entropy_per_input": (-2.0, -1.0, -0.5),  # SAC's target entropy = this x nu ("auto" is -1)
    },
    "ppo": {  # rl-zoo3's PPO space, narrowed to the levers that matter at batch scale, and the reward weight
        "learning_rate": (1e-4, 1.5e-3),  # log-uniform
        "lr_schedule": ("constant", "linear"),
        "n_envs": (32, 64, 128),
        "n_steps": (64, 128, 256, 512),  # per env: the rollout is n_envs x n_steps
        "batch_size": (1024, 2048, 4096),
        "n_epochs": (3, 5, 10),
        "gamma": (0.98, 0.99, 0.995),
        "net_width": (64, 128, 256),
        "log_std_init": (-2.0, -1.0, -0.5),
        "rate_weight": (1.0, 10.0, 30.0),  # reward="rate"'s input-rate weight
    },
}
TRAIN_KWARGS = ("n_envs", "lr_schedule", "rate_weight")  # trial parameters that are TrainConfig fields


def _optuna():
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('the search needs optuna: pip install "nmpc_gym[tune]"') from exc
    return optuna


def trial_hyperparameters(trial: Any, nu: int, algo: str = "sac") -> dict[str, Any]:
    """The SB3 hyperparameters of a trial, and (for PPO) the TrainConfig fields listed in TRAIN_KWARGS."""
    space = SEARCH_SPACES[algo]
    width = trial.suggest_categorical("net_width", list(space["net_width"]))
    lr = trial.suggest_float("learning_rate", *space["learning_rate"], log=True)
    gamma = trial.suggest_categorical("gamma", list(space["gamma"]))
    if algo == "sac":
        return {
            "gamma": gamma,
            "learning_rate": lr,
            "tau": trial.suggest_categorical("tau", list(space["tau"])),
            "target_entropy": nu
            * trial.suggest_categorical("target_entropy_per_input", list(space["target_entropy_per_input"])),
            "policy_kwargs": {"net_arch": [width, width]},
        }
    out = {
        "gamma": gamma,
        "learning_rate": lr,
        "policy_kwargs": {
            "net_arch": [width, width],
            "log_std_init": trial.suggest_categorical("log_std_init", list(space["log_std_init"])),
        },
    }
    for key in ("n_steps", "batch_size", "n_epochs", "n_envs", "lr_schedule", "rate_weight"):
        out[key] = trial.suggest_categorical(key, list(space[key]))
    return out


def trial_config(
    algo: str, hp: dict[str, Any], steps: int, seed: int, eval_freq: int, fields: dict[str, Any]
) -> TrainConfig:
    """A trial's training: ``SHIPPED[algo]`` with the trial's hyperparameters over the table and its fields
    (PPO: n_envs, lr_schedule, rate_weight; the input-rate reward), no tolerance bonus, the trial's budget."""
    base = shipped_config(algo)
    extra = {"reward": "rate"} if algo == "ppo" else {}
    return replace(
        base,
        hyperparameters={**base.hyperparameters, **hp},
        steps=steps,
        seed=seed,
        eval_freq=eval_freq,
        checkpoint_freq=steps,
        tolerance=None,
        **extra,
        **fields,
    )


def tune(
    env_id: str,
    *,
    storage: Path,
    trials: int,
    steps: int,
    seed: int = 0,
    sampler_seed: int = 0,
    out: Path = Path("runs/tune"),
    eval_freq: int = 5_000,
    algo: str = "ppo",
) -> list[dict[str, Any]]:
    """Run ``trials`` more trials of the study in ``storage`` (created if missing); returns report(storage).

    Every trial trains with ``seed`` (``trial_config``); ``sampler_seed`` seeds the TPE sampler (give each
    process its own). PPO trials train on the native batch with ``reward="rate"`` (the shipped PPO's reward)."""
    import gymnasium as gym

    from agents.rl.training import train

    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    nu = gym.make(env_id).unwrapped.task.nu
    if algo not in SEARCH_SPACES:
        raise ValueError(f"no search space for {algo!r}; valid: {list(SEARCH_SPACES)}")
    study = optuna.create_study(
        study_name=f"{algo}_{env_id.split('/')[-1]}",
        storage=f"sqlite:///{storage}",
        direction="minimize",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=4),
    )

    def objective(trial: Any) -> float:
        hp = trial_hyperparameters(trial, nu, algo)
        fields = {k: hp.pop(k) for k in TRAIN_KWARGS if k in hp}
        if algo == "ppo" and hp["batch_size"] > fields["n_envs"] * hp["n_steps"]:
            raise optuna.TrialPruned("the minibatch is larger than the rollout")  # the same as batch = rollout
        config = trial_config(algo, hp, steps, seed, eval_freq, fields)
        meta = train(env_id, config, out=Path(out) / f"trial{trial.number}")
        trial.set_user_attr("train_wall_s", meta["train_wall_s"])
        trial.set_user_attr("curve", list(zip(meta["validation_timesteps"], meta["validation_score"], strict=True)))
        return meta["chosen_score"]

    study.optimize(objective, n_trials=trials)
    return report(storage)


def report(storage: Path) -> list[dict[str, Any]]:
    """Every finished trial of every study in ``storage``: params, score, wall time, sorted by score."""
    optuna = _optuna()
    rows = []
    for summary in optuna.get_all_study_summaries(f"sqlite:///{storage}"):
        study = optuna.load_study(study_name=summary.study_name, storage=f"sqlite:///{storage}")
        for t in study.trials:
            if t.value is not None:
                rows.append(
                    {
                        "study": summary.study_name,
                        "trial": t.number,
                        "score": t.value,
                        **t.params,
                        "train_wall_s": t.user_attrs.get("train_wall_s"),
                        "curve": t.user_attrs.get("curve"),
                    }
                )
    return sorted(rows, key=lambda r: r["score"])


def report_markdown(rows: list[dict[str, Any]]) -> str:
    """One table per study: every trial's parameters, score and wall time."""
    out = []
    for study in sorted({r["study"] for r in rows}):
        trials = [r for r in rows if r["study"] == study]
        params = [k for k in trials[0] if k not in ("study", "trial", "score", "train_wall_s", "curve")]
        lines = [
            f"### {study} ({len(trials)} trials)",
            "",
            "| trial | score | " + " | ".join(params) + " | wall [s] |",
            "|---" * (len(params) + 3) + "|",
        ]
        for r in trials:
            vals = [f"{r[k]:.2e}" if isinstance(r[k], float) and k == "learning_rate" else str(r[k]) for k in params]
            lines.append(f"| {r['trial']} | {r['score']:.3f} | " + " | ".join(vals) + f" | {r['train_wall_s']:.0f} |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def unfinished(storage: Path, study: str) -> list[tuple[int, str]]:
    """(trial number, state) of every trial of ``study`` in ``storage`` that did not complete."""
    optuna = _optuna()
    trials = optuna.load_study(study_name=study, storage=f"sqlite:///{storage}").trials
    return [(t.number, t.state.name) for t in trials if t.state != optuna.trial.TrialState.COMPLETE]


def write_page(storage: Path, algo: str, env_id: str, out: Path, command: str) -> Path:
    """A markdown page of one study: the search space, every trial (best first) and the best trial's curve."""
    study = f"{algo}_{env_id.split('/')[-1]}"
    rows = [r for r in report(storage) if r["study"] == study]
    if not rows:
        raise ValueError(f"no finished trial of study {study!r} in {storage}")
    best = rows[0]
    total = sum(r["train_wall_s"] or 0 for r in rows)
    lines = [
        f"# {algo.upper()} hyperparameter search on {env_id.split('/')[-1]} (recorded)",
        "",
        f"Generated by `{command}` from the Optuna study `{study}` in `{storage}` (TPE sampler, 4 random "
        "start-up trials, training seed 0, one torch thread). Each trial trains on the native batch with "
        "the input-rate reward and is scored by its best validation score (geometric mean of RMSE / PID's "
        "RMSE on the validation episodes, seeds >= 10000; lower is better).",
        "",
        f"Search space: {SEARCH_SPACES[algo]}.",
        "",
        f"Budget: {len(rows)} trials, {total / 60:.0f} min of one core in all"
        + "".join(f"; trial {n} not counted ({state}: it did not finish)" for n, state in unfinished(storage, study))
        + ".",
        "",
        report_markdown(rows).split("\n", 2)[2],
        "",
        f"Best: trial {best['trial']}, score {best['score']:.3f}; its validation curve (steps: score): "
        + ", ".join(f"{t / 1e6:.2f}M: {v:.3f}" for t, v in (best["curve"] or [])),
        "",
    ]
    Path(out).write_text("\n".join(lines))
    return Path(out)


# python -m experiments.rl.tuning ENV_ID STORAGE TRIALS STEPS [SAMPLER_SEED [ALGO [EVAL_FREQ]]]
if __name__ == "__main__":
    import sys

    env_id, storage, trials, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    algo = sys.argv[6] if len(sys.argv) > 6 else "ppo"
    if trials > 0:
        rows = tune(
            env_id,
            storage=storage,
            trials=trials,
            steps=steps,
            sampler_seed=int(sys.argv[5]) if len(sys.argv) > 5 else 0,
            algo=algo,
            eval_freq=int(sys.argv[7]) if len(sys.argv) > 7 else 5_000,
        )
        print(json.dumps(rows[:3], indent=1))
    if algo == "ppo":
        print(
            write_page(
                storage,
                algo,
                env_id,
                storage.with_name(f"rl_tuning_{algo}.md"),
                "python -m experiments.rl.tuning " + " ".join(sys.argv[1:]),
            )
        )
