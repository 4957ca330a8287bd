"""Tables and figures of a run directory, made from its saved files (never by re-running)."""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.evaluation.episode import Episode
from nmpc_gym.evaluation.metrics import (
    LOST_LEVEL,
    TAIL_FACTOR,
    TAIL_FLOOR,
    bootstrap_ci,
    bootstrap_cis,
    in_tail,
    lost_reference,
    lost_scale,
)
from nmpc_gym.evaluation.run_directory import RunDirectoryError, episode_key, row_key, upgrade_header
from nmpc_gym.evaluation.spec import Variant
from nmpc_gym.evaluation.table import Row, Table
from nmpc_gym.references import STEPS

# (column, header, format) of the summary tables
TRACKING = (
    ("nrmse_worst", "nRMSE (worst output)", "{:.3f}"),
    ("rmse_worst", "RMSE (worst)", "{:.4f}"),
    ("max_error_0", "max abs error y0", "{:.3f}"),
    ("effort_0", "effort u0", "{:.3g}"),
)
STEP = (
    ("rmse_worst", "RMSE (worst)", "{:.4f}"),
    ("overshoot_pct_0", "overshoot y0 %", "{:.1f}"),
    ("settling_time_0", "2% settling y0 [s]", "{:.2f}"),
    ("rise_time_0", "rise y0 [s]", "{:.3f}"),
    ("steady_offset_pct_0", "offset y0 % (last 1 s)", "{:.2f}"),
)
COMPUTE = (
    ("ct_p50_ms", "p50 [ms]", "{:.4f}"),
    ("ct_p95_ms", "p95 [ms]", "{:.4f}"),
    ("ct_max_ms", "max [ms]", "{:.3f}"),
    ("deadline_misses", "deadline misses", "{:.1f}"),
)


def quality_column(reference: str) -> str:
    """The metrics.csv column that scores tracking quality on ``reference``: RMSE on steps (nRMSE is undefined
    there, r being constant), nRMSE otherwise."""
    return (STEP if reference in STEPS else TRACKING)[0][0]


def read_rows(path: Path) -> list[Row]:
    """The rows of a run directory's metrics.csv, each a read-only ``{column: cell text}`` mapping (``failed``
    as a bool).

    The cells are held by column (``table.Table``: a float per number, a code per repeated text), so a million
    rows take a few hundred MB rather than a few GB of dicts of strings.

    Raises:
        RunDirectoryError: two rows are the same episode (a summary of them would count it twice), a row has
            another number of cells than the header, or a ``failed`` cell is neither "True" nor "False".
    """
    file = Path(path) / "metrics.csv"
    try:
        table = Table.read(file, bools=("failed",))
        table.rename(upgrade_header(table.fieldnames))  # the header of an earlier version in today's names
        rows = table.rows()
    except ValueError as exc:
        raise RunDirectoryError(str(exc)) from None
    variants: dict[str, Variant] = {}

    def key(row: Row) -> str:  # row_key, each distinct spec parsed once
        spec = row["spec"]
        if spec not in variants:
            variants[spec] = Variant.from_json(spec)
        return episode_key(row["env"], row["reference"], int(row["seed"]), variants[spec])

    hashes = np.fromiter((hash(key(r)) for r in rows), np.int64, len(rows))
    order = np.argsort(hashes, kind="stable")
    same = np.nonzero(hashes[order][1:] == hashes[order][:-1])[0]
    seen: dict[str, int] = {}
    for i in sorted(set(order[same].tolist()) | set(order[same + 1].tolist())):  # the rows that may repeat
        k = key(rows[i])
        if k in seen:
            raise RunDirectoryError(
                f"{file} line {i + 2} repeats the episode {k} of line {seen[k] + 2}; it is not summarised"
            )
        seen[k] = i
    return rows


def number(v: str) -> float:
    """A metrics.csv cell as a float (NaN for an empty or non-numeric cell)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def column_mean(rows: Sequence[Mapping[str, str]], column: str) -> float:
    """Mean of a metrics.csv column over rows, its non-finite cells left out (NaN if none is finite)."""
    vals = [v for v in (number(r[column]) for r in rows) if math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def mean_ci(values: list[float], fmt: str, statistic: str = "mean") -> str:
    """'estimate [low, high]' with the 95 % bootstrap interval of the statistic ("mean", "median" or "iqm",
    ``metrics.bootstrap_ci``); the estimate alone for one value."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    est, lo, hi = bootstrap_ci(np.array(finite), statistic=statistic)
    return f"{fmt.format(est)} [{fmt.format(lo)}, {fmt.format(hi)}]" if len(finite) > 1 else fmt.format(est)


def lost_cell(values: list[float], scale: float | None) -> str:
    """ "k/n": the episodes of a group that lost the reference (``metrics.lost_reference``: error above the
    reference's ``scale``), of its finite ones; "n/a" without a scale."""
    finite = np.array([v for v in values if math.isfinite(v)])
    if not finite.size or scale is None:
        return "n/a"
    return f"{int(lost_reference(finite, scale).sum())}/{finite.size}"


def tail_cell(values: list[float]) -> str:
    """ "k/n": the episodes of a group in its tail (``metrics.in_tail``: far above the group's own median), of its
    finite ones."""
    finite = np.array([v for v in values if math.isfinite(v)])
    return "n/a" if not finite.size else f"{int(in_tail(finite).sum())}/{finite.size}"


@functools.cache
def _step_sizes(env_id: str) -> tuple[float, ...] | None:
    try:
        unwrapped: Any = gym.make(env_id).unwrapped
        return tuple(unwrapped.task.plant.references.step_size)
    except (gym.error.Error, AttributeError):
        return None


def lost_scale_of(env_id: str, reference: str) -> float | None:
    """``metrics.lost_scale`` of an env and reference: 1 for nRMSE; on a step reference the plant's step size,
    None if ``env_id`` is not a registered nmpc_gym env."""
    if reference not in STEPS:
        return 1.0
    sizes = _step_sizes(env_id)
    return None if sizes is None else lost_scale(reference, sizes)


def columns_of(reference: str) -> tuple[tuple[str, str, str], ...]:
    """The summary table's columns for a reference: STEP on steps, TRACKING otherwise (the first scores it)."""
    return STEP if reference in STEPS else TRACKING  # quality_column(reference) is the first


def row_samples(
    rows: Sequence[Mapping[str, Any]], cols: tuple[tuple[str, str, str], ...], tail: bool = True
) -> list[tuple[list[float], str, str]]:
    """(values, format, statistic) of a table row's interval cells in their order: the first column's mean,
    (``tail``) its median and IQM, then every other column's mean."""
    values = [[number(r[c]) for r in rows] for c, _, _ in cols]
    first = [(values[0], cols[0][2], s) for s in (("mean", "median", "iqm") if tail else ("mean",))]
    return first + [(v, f, "mean") for v, (_, _, f) in zip(values[1:], cols[1:], strict=True)]


TAIL_HEADERS = ("median [95 % CI]", "IQM [95 % CI]", "lost", "tail")


def summary_markdown(
    rows: Sequence[Mapping[str, str]],
    training: dict[tuple[str, str], str] | None = None,
    figures: list[str] | None = None,
) -> str:
    """Mean [95 % CI] over seeds per agent x env x reference, compute cost per agent x env.

    ``training`` adds a "training cost" column to the compute table: {(agent, env): text}. ``figures``
    (paths relative to the summary) are shown first, the quality-compute frontier at the top.
    """
    groups: dict[tuple[str, str, str], list[Mapping[str, str]]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["reference"], r["variant"])].append(r)
    envs = list(dict.fromkeys(r["env"] for r in rows))
    refs = list(dict.fromkeys(r["reference"] for r in rows))
    agents = list(dict.fromkeys(r["variant"] for r in rows))
    lines = [
        "# Evaluation summary",
        "",
        "Mean over seeds [95 % bootstrap confidence interval of the mean]. For the first metric of each "
        "table (nRMSE; RMSE on steps) also the median and the interquartile mean (IQM, the mean of the "
        "middle half: scipy.stats.trim_mean(x, 0.25)) with their 95 % bootstrap intervals, and the "
        f"two counts of its episodes (k of n): lost, those that lost the reference (an error above "
        f"{LOST_LEVEL:g}x the reference's scale: nRMSE above {LOST_LEVEL:g}, no closer than a constant output at the "
        "reference's mean; on steps RMSE above the plant's step size), and tail, those far above their group's own "
        f"median (above {TAIL_FACTOR:g}x it and above {TAIL_FLOOR:g}): a mean far above the median and IQM is set "
        "by a few episodes. nRMSE = "
        "RMSE(y - r) / std(r) after the first 0.5 s (n/a for steps, where r is constant then); tracking "
        "metrics use the true outputs.",
        "",
    ]
    if figures:
        frontier = [f for f in figures if f.endswith("frontier.png")]
        lines += [
            "## Quality against compute",
            "",
            *[f"![quality-compute frontier]({f})" for f in frontier],
            "",
            "Figures: " + ", ".join(f"[{Path(f).stem}]({f})" for f in figures if f not in frontier),
            "",
        ]
    tracking = [
        (env, ref, agent, [r for r in g if not r["failed"]], g)
        for env in envs
        for ref in refs
        for agent in agents
        if (g := groups.get((env, ref, agent), []))
    ]
    compute = [
        (agent, env, g)
        for agent in agents
        for env in envs
        if (g := [r for ref in refs for r in groups.get((env, ref, agent), []) if not r["failed"]])
    ]
    samples: dict[tuple[str, ...], list[tuple[list[float], str, str]]] = {
        (env, ref, agent): row_samples(ok, columns_of(ref)) for env, ref, agent, ok, _ in tracking
    }
    samples |= {(agent, env): row_samples(g, COMPUTE, tail=False) for agent, env, g in compute}
    bootstrap_cis([(np.array(v), s) for cells in samples.values() for v, _, s in cells])  # together: shared draws
    for env in envs:
        lines += [f"## {env}", ""]
        for ref in refs:
            cols = columns_of(ref)
            headers = [cols[0][1], *TAIL_HEADERS, *(c[1] for c in cols[1:])]
            lines += [
                f"### {ref}",
                "",
                "| agent | " + " | ".join(headers) + " | failed/diverged |",
                "|---" * (len(headers) + 2) + "|",
            ]
            for e, r_, agent, ok, g in tracking:
                if (e, r_) != (env, ref):
                    continue
                cells = [mean_ci(v, f, st) for v, f, st in samples[(env, ref, agent)]]
                first = [number(r[cols[0][0]]) for r in ok]
                cells[3:3] = [lost_cell(first, lost_scale_of(env, ref)), tail_cell(first)]
                bad = f"{sum(1 for r in g if r['failed'])}/{sum(r.get('diverged') == 'True' for r in ok)}"
                lines.append(f"| {agent} | " + " | ".join(cells) + f" | {bad} |")
            lines.append("")
    training = training or {}
    lines += [
        "## Compute time per control step (act), all references and seeds",
        "",
        "| agent | env | " + " | ".join(c[1] for c in COMPUTE) + " | training cost |",
        "|---" * (len(COMPUTE) + 3) + "|",
    ]
    for agent, env, _ in compute:
        cells = [mean_ci(v, f, st) for v, f, st in samples[(agent, env)]]
        lines.append(f"| {agent} | {env} | " + " | ".join(cells) + f" | {training.get((agent, env), '')} |")
    return "\n".join(lines) + "\n"


def signal_names(env_id: str, ny: int, nu: int) -> tuple[list[str], list[str]]:
    """Output and input names with units of a registered env's plant (y0.., u0.. when it is not registered)."""
    try:
        unwrapped: Any = gym.make(env_id).unwrapped
        plant = unwrapped.plant
    except (gym.error.Error, AttributeError):
        return [f"y{i}" for i in range(ny)], [f"u{j}" for j in range(nu)]
    return (
        [f"{n} [{u}]" for n, u in zip(plant.output_names, plant.output_units, strict=True)],
        [f"{n} [{u}]" for n, u in zip(plant.input_names, plant.input_units, strict=True)],
    )


def load_episode(episodes: Path, row: Mapping[str, str]) -> Episode:
    """The Episode of a metrics.csv row from a run's episodes/ directory."""
    return Episode.load(Path(episodes) / f"{row_key(row)}.npz")


def write_figures(run: Path, rows: Sequence[Mapping[str, str]], seed: int | None = None) -> list[Path]:
    """PNG figures: per env x reference, reference vs output, error and input per agent (one seed), the
    compute-time distribution per agent and env, and the quality-compute frontier (``frontier.png``).
    Needs matplotlib (the ``plots`` extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('figures need matplotlib: pip install "nmpc_gym[plots]"') from exc
    run = Path(run)
    figdir = run / "figures"
    figdir.mkdir(exist_ok=True)
    ok = [r for r in rows if not r["failed"]]
    if not ok:
        return []
    seed = int(ok[0]["seed"]) if seed is None else seed
    episodes = run / "episodes"
    written = []
    by_case: dict[tuple[str, str], list[Mapping[str, str]]] = defaultdict(list)
    for r in ok:
        if int(r["seed"]) == seed:
            by_case[(r["env"], r["reference"])].append(r)
    for (env, ref), group in by_case.items():
        eps = [(r["variant"], load_episode(episodes, r)) for r in group]
        ny, nu = eps[0][1].outputs.shape[1], eps[0][1].actions.shape[1]
        fig, axes = plt.subplots(2 * ny + nu, 1, figsize=(9, 2.2 * (2 * ny + nu)), sharex=True)
        for i in range(ny):
            axes[i].plot(eps[0][1].times, eps[0][1].references[:, i], "k--", lw=1.5, label="reference")
        y_names, u_names = signal_names(env, ny, nu)
        for i in range(ny):
            axes[i].set_ylabel(y_names[i])
            axes[ny + i].set_ylabel(f"error {y_names[i]}")
        for j in range(nu):
            axes[2 * ny + j].set_ylabel(u_names[j])
        for name, ep in eps:
            for i in range(ny):
                axes[i].plot(ep.times, ep.outputs[:, i], lw=1, label=name)
                axes[ny + i].plot(ep.times, ep.outputs[:, i] - ep.references[:, i], lw=1)
            for j in range(nu):
                axes[2 * ny + j].plot(ep.times[:-1], ep.actions[:, j], lw=0.8)
        axes[0].legend(fontsize=7, ncol=4, loc="upper right")
        axes[0].set_title(f"{env}, {ref}, seed {seed}")
        axes[-1].set_xlabel("time [s]")
        fig.tight_layout()
        path = figdir / f"{env.split('/')[-1]}_{ref}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    # compute-time distribution
    envs = list(dict.fromkeys(r["env"] for r in ok))
    agents = list(dict.fromkeys(r["variant"] for r in ok))
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.5), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        data, labels = [], []
        for agent in agents:
            rs = [r for r in ok if r["env"] == env and r["variant"] == agent]
            if not rs:
                continue
            cts = np.concatenate([load_episode(episodes, r).compute_times for r in rs[:3]]) * 1e3
            data.append(np.maximum(cts, 1e-4))
            labels.append(agent)
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, fontsize=7)
        ax.set_yscale("log")
        ax.set_title(env.split("/")[-1], fontsize=9)
        ax.set_ylabel("act() time [ms]")
    fig.tight_layout()
    path = figdir / "compute_time.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    written.append(frontier_figure(ok, episodes, figdir / "frontier.png"))
    return written


def frontier_points(rows: Sequence[Mapping[str, str]]) -> dict[str, dict[str, tuple[float, float, float, float]]]:
    """{env: {agent: (act() p50 [ms], mean nRMSE, lowest and highest per-reference mean nRMSE)}}.

    nRMSE is the worst output's, averaged over seeds per reference, then geometrically over the references
    where it is defined (not on steps, where r is constant after the transient): on a log axis, and with
    references whose nRMSE differ by orders of magnitude, the arithmetic mean would only show the worst
    reference. The p50 is the median over episodes.
    """
    out: dict[str, dict[str, tuple[float, float, float, float]]] = defaultdict(dict)
    for env in dict.fromkeys(r["env"] for r in rows):
        for agent in dict.fromkeys(r["variant"] for r in rows):
            rs = [r for r in rows if r["env"] == env and r["variant"] == agent]
            per_ref = []
            for ref in dict.fromkeys(r["reference"] for r in rs):
                vals = [number(r["nrmse_worst"]) for r in rs if r["reference"] == ref]
                vals = [v for v in vals if math.isfinite(v)]
                if vals:
                    per_ref.append(float(np.mean(vals)))
            cts = [number(r["ct_p50_ms"]) for r in rs]
            if per_ref and rs:
                geo = float(np.exp(np.mean(np.log(np.maximum(per_ref, 1e-12)))))
                out[env][agent] = (float(np.median(cts)), geo, min(per_ref), max(per_ref))
    return out


def frontier_figure(rows: Sequence[Mapping[str, str]], episodes: Path, path: Path) -> Path:
    """The quality-compute frontier: per plant, tracking nRMSE against act() p50 (log-log), one marker per
    agent with its spread over references, and the control period dt as a vertical line."""
    import matplotlib.pyplot as plt

    points = frontier_points(rows)
    envs = list(points)
    fig, axes = plt.subplots(1, max(len(envs), 1), figsize=(4.8 * max(len(envs), 1), 4.0), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=False):
        for agent, (ct, mean, lo, hi) in points[env].items():
            err = [[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]]  # the geometric mean of equal values may round off
            ax.errorbar([max(ct, 1e-4)], [mean], yerr=err, fmt="o", capsize=3, label=agent)
            ax.annotate(agent, (max(ct, 1e-4), mean), textcoords="offset points", xytext=(4, 4), fontsize=7)
        first = next(r for r in rows if r["env"] == env)
        dt_ms = 1e3 * load_episode(episodes, first).dt
        ax.axvline(dt_ms, color="k", ls="--", lw=1, label=f"dt = {dt_ms:g} ms")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("act() p50 [ms]")
        ax.set_ylabel("nRMSE (worst output)")
        ax.set_title(env.split("/")[-1], fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(
        "Tracking quality against compute: geometric mean over references of the mean over seeds, bars the "
        "range over references; lower left is better, right of dt misses the control period",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
