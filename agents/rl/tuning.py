"""A recorded hyperparameter search for SAC with Optuna (the ``[tune]`` extra).

Each trial trains with ``training.train`` for a short budget and is scored by its best validation score
(geometric mean of RMSE / PID's RMSE on the validation episodes, lower is better). The study lives in an
SQLite file, so several processes (one torch thread each) can run trials of the same study side by side,
and an interrupted search resumes; ``report(storage)`` lists every trial.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

SEARCH_SPACE = {  # what matters for SAC on these tasks (rl-zoo3's SAC space, narrowed for 2 cores)
    "gamma": (0.95, 0.98, 0.99),
    "learning_rate": (3e-4, 3e-3),  # log-uniform
    "net_width": (64, 128, 256),  # two hidden layers
    "tau": (0.005, 0.02),
    "target_entropy_per_input": (-2.0, -1.0, -0.5),  # SAC's target entropy = this x nu ("auto" is -1)
}


def _optuna():
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('the search needs optuna: pip install "nmpc_gym[tune]"') from exc
    return optuna


def trial_hyperparameters(trial: Any, nu: int) -> dict[str, Any]:
    width = trial.suggest_categorical("net_width", list(SEARCH_SPACE["net_width"]))
    return {"gamma": trial.suggest_categorical("gamma", list(SEARCH_SPACE["gamma"])),
            "learning_rate": trial.suggest_float("learning_rate", *SEARCH_SPACE["learning_rate"], log=True),
            "tau": trial.suggest_categorical("tau", list(SEARCH_SPACE["tau"])),
            "target_entropy": nu * trial.suggest_categorical("target_entropy_per_input",
                                                             list(SEARCH_SPACE["target_entropy_per_input"])),
            "policy_kwargs": {"net_arch": [width, width]}}


def tune(env_id: str, *, storage: Path, trials: int, steps: int, seed: int = 0, sampler_seed: int = 0,
         out: Path = Path("runs/tune"), eval_freq: int = 5_000) -> list[dict[str, Any]]:
    """Run ``trials`` more trials of the study in ``storage`` (created if missing); returns report(storage).

    Every trial trains with ``seed``; ``sampler_seed`` seeds the TPE sampler (give each process its own)."""
    import gymnasium as gym

    from agents.rl.training import train

    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    nu = gym.make(env_id).unwrapped.task.nu
    study = optuna.create_study(study_name=f"sac_{env_id.split('/')[-1]}", storage=f"sqlite:///{storage}",
                                direction="minimize", load_if_exists=True,
                                sampler=optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=4))

    def objective(trial: Any) -> float:
        hp = trial_hyperparameters(trial, nu)
        meta = train(env_id, algo="sac", steps=steps, seed=seed, out=Path(out) / f"trial{trial.number}",
                     eval_freq=eval_freq, checkpoint_freq=steps, hyperparameters=hp)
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
                rows.append({"study": summary.study_name, "trial": t.number, "score": t.value, **t.params,
                             "train_wall_s": t.user_attrs.get("train_wall_s"), "curve": t.user_attrs.get("curve")})
    return sorted(rows, key=lambda r: r["score"])


def report_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| study | trial | score | gamma | learning rate | width | tau | entropy / nu | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['study']} | {r['trial']} | {r['score']:.3f} | {r['gamma']} | {r['learning_rate']:.2e} | "
                     f"{r['net_width']} | {r['tau']} | {r['target_entropy_per_input']} | {r['train_wall_s']:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m agents.rl.tuning ENV_ID STORAGE TRIALS STEPS [SAMPLER_SEED]
    import sys

    env_id, storage, trials, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    rows = tune(env_id, storage=storage, trials=trials, steps=steps,
                sampler_seed=int(sys.argv[5]) if len(sys.argv) > 5 else 0)
    print(json.dumps(rows[:3], indent=1))
