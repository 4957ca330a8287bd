"""Reporting RL across training seeds, as RL papers do: interquartile means with stratified bootstrap intervals
(the ``rliable`` package, Agarwal et al. 2021) over training seeds x evaluation episodes, and learning curves
against env steps and against wall-clock time with a band over seeds."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

BOOTSTRAP_REPS = 2000
CI = 0.95


def _rliable():
    try:
        from rliable import library, metrics
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('the seed statistics need rliable: pip install "nmpc_gym[rl]"') from exc
    return library, metrics


def seed_statistics(scores: dict[str, np.ndarray], seed: int = 0) -> dict[str, dict[str, float]]:
    """IQM and mean with stratified bootstrap 95 % intervals, per method.

    Args:
        scores: {method: (training seeds, episodes) array}; the episodes are rliable's "tasks" (every run is
            evaluated on the same episodes), the bootstrap resamples the training seeds within each episode.
        seed: the bootstrap's random state (the intervals are reproducible).

    Returns:
        {method: {"iqm", "iqm_lo", "iqm_hi", "mean", "mean_lo", "mean_hi", "worst_seed_mean", "runs"}}.
    """
    library, metrics = _rliable()

    def aggregate(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    clean = {k: np.asarray(v, float) for k, v in scores.items()}
    for k, v in clean.items():
        if v.ndim != 2 or not np.isfinite(v).all():
            raise ValueError(f"scores[{k!r}] must be a finite (seeds, episodes) array, got shape {v.shape}")
    # rliable's StratifiedBootstrap draws its indices from numpy's global generator (its random_state reaches
    # only arch's base class): seed that for the call and put its state back
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch: random_state is deprecated
            point, interval = library.get_interval_estimates(
                clean,
                aggregate,
                reps=BOOTSTRAP_REPS,
                confidence_interval_size=CI,
                random_state=np.random.RandomState(seed),
            )
    finally:
        np.random.set_state(state)
    return {
        k: {
            "iqm": float(point[k][0]),
            "iqm_lo": float(interval[k][0, 0]),
            "iqm_hi": float(interval[k][1, 0]),
            "mean": float(point[k][1]),
            "mean_lo": float(interval[k][0, 1]),
            "mean_hi": float(interval[k][1, 1]),
            "worst_seed_mean": float(np.max(clean[k].mean(axis=1))),
            "runs": int(clean[k].shape[0]),
        }
        for k in clean
    }


def curve_bands(metas: list[dict[str, Any]], x: str = "steps") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, median, min, max) of the validation score over seeds' metadata, on a common grid.

    ``x`` is "steps" (the validations' env steps) or "wall" (their wall-clock seconds since the training
    started); each seed's curve is interpolated (in log score) onto the grid shared by all seeds."""
    key = {"steps": "validation_timesteps", "wall": "validation_wall_s"}[x]
    curves = [
        (np.asarray(m[key], float), np.log(np.asarray(m["validation_score"], float))) for m in metas if m.get(key)
    ]
    if not curves:
        raise ValueError(f"no seed has {key!r} in its metadata")
    lo, hi = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
    grid = np.linspace(lo, hi, 60)
    ys = np.array([np.interp(grid, cx, cy) for cx, cy in curves])
    return grid, np.exp(np.median(ys, axis=0)), np.exp(ys.min(axis=0)), np.exp(ys.max(axis=0))


def learning_curves_figure(groups: dict[str, list[dict[str, Any]]], out: Path) -> Path:
    """Validation score against env steps (left) and wall-clock (right), the median over seeds with the min-max
    band, one line per group (e.g. "ppo InvertedPendulum-v0") of training seeds' metadata."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for label, metas in groups.items():
        for ax, x, scale in ((axes[0], "steps", 1e6), (axes[1], "wall", 60.0)):
            grid, med, lo, hi = curve_bands(metas, x)
            (line,) = ax.plot(grid / scale, med, label=f"{label} ({len(metas)} seeds)")
            ax.fill_between(grid / scale, lo, hi, color=line.get_color(), alpha=0.2)
    axes[0].set_xlabel("env steps [millions]")
    axes[1].set_xlabel("wall-clock [min] (one core per training)")
    axes[0].set_ylabel("validation RMSE / PID's (geo. mean)")
    for ax in axes:
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle("Learning curves: median over training seeds, band = min-max", fontsize=10)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)
