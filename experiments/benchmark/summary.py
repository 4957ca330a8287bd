"""The ``summary`` part (only with ``--only``): the summary of a large study in bounded memory.

``bootstrap_ci`` of the mean, median and IQM at ``--summary-n`` values and of the mean at ``--summary-mean-n``,
``read_rows`` of ``--summary-read-rows`` rows, and ``read_rows`` + ``summary_markdown`` of a ``--summary-rows``
table with every metric finite (its worst case: every interval computed); each in a fresh process: wall and CPU
time, the peak RSS and the peak above the process's own after its imports. A row of the record holds each
measurement under ``"new"`` (the package's implementation).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.benchmark.record import ROOT

SUMMARY_N = (2000, 10000)  # bootstrap_ci of the mean, median and IQM at these many values
SUMMARY_MEAN_N = (100_000, 1_000_000)  # bootstrap_ci of the mean alone (the normal interval above EXACT_MAX_N)
SUMMARY_READ_ROWS = (100_000, 1_000_000)  # read_rows alone
SUMMARY_ROWS = 1_000_000  # the n-row summary (read_rows + summary_markdown) of --summary-rows
STATISTICS = ("mean", "median", "iqm")


def summary_table(path: Path, rows: int, seed: int = 0) -> Path:
    """A metrics.csv of ``rows`` episodes (pid and zero on Van der Pol, sine, seeds 0..rows/2 - 1) with every
    metric finite (lognormal), so the summary computes every interval it has: its worst case."""
    import csv

    from nmpc_gym.evaluation.run_directory import columns
    from nmpc_gym.evaluation.spec import Variant

    cols = columns(1, 1)
    rng = np.random.default_rng(seed)
    path.mkdir(parents=True, exist_ok=True)
    with open(path / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        fixed = {"env": "nmpc_gym/VanDerPol-v1", "reference": "sine", "failed": False, "error": "", "diverged": False}
        for start in range(0, rows, 10_000):
            m = min(10_000, rows - start)
            values = rng.lognormal(-3.0, 1.0, (m, len(cols)))
            for k in range(m):
                i = start + k
                agent = ("pid", "zero")[i % 2]
                own = {"variant": agent, "seed": i // 2, "spec": Variant(agent).to_json(), "steps": 50}
                w.writerow(
                    [
                        own.get(c, fixed.get(c, float(values[k, j]))) if c != "deadline_misses" else 0
                        for j, c in enumerate(cols)
                    ]
                )
    return path


def summary_child(task: dict) -> dict:
    """One measurement in this (fresh) process: wall and CPU time, and the peak RSS above the process's own
    after its imports and data (``resource.getrusage``). ``task["what"]`` is "bootstrap" (``bootstrap_ci`` of
    ``task["n"]`` lognormal values for ``task["statistic"]``), "read_rows" or "summary" (of ``task["path"]``)."""
    import resource

    from nmpc_gym.evaluation.metrics import bootstrap_ci
    from nmpc_gym.evaluation.report import read_rows, summary_markdown

    def rss_mb() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KB on Linux

    import scipy.stats  # noqa: F401 - imported before the baseline, as in a run's process

    if task["what"] not in ("bootstrap", "read_rows", "summary"):
        raise ValueError(f"unknown summary measurement {task['what']!r}; valid: ['bootstrap', 'read_rows', 'summary']")
    values = np.random.default_rng(1).lognormal(-3.0, 1.0, task.get("n", 0))
    base = rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {}
    if task["what"] == "bootstrap":
        out["interval"] = list(bootstrap_ci(values, statistic=task["statistic"]))
    elif task["what"] == "read_rows":
        out["rows"] = len(read_rows(Path(task["path"])))
    else:
        rows = read_rows(Path(task["path"]))
        out["rows"], out["summary_chars"] = len(rows), len(summary_markdown(rows))
    out.update(
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        peak_rss_mb=rss_mb(),
        added_peak_mb=rss_mb() - base,
    )
    return out


def in_child(task: dict) -> dict:
    """``summary_child(task)`` in a fresh process (``python -m experiments.benchmark --summary-child``), or
    ``{"error": its last line of stderr}`` if it failed (a measurement that runs out of memory, say)."""
    cmd = [sys.executable, "-m", "experiments.benchmark", "--summary-child", json.dumps(task)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_summary(rows: int, stat_n: tuple[int, ...], mean_n: tuple[int, ...], read_rows: tuple[int, ...]) -> dict:
    """bootstrap_ci (mean, median and IQM at ``stat_n`` values, the mean at ``mean_n``) and read_rows of
    ``read_rows`` rows, each in a fresh process, and the ``rows``-row summary (read_rows + summary_markdown)
    of a ``summary_table``."""
    import shutil
    import tempfile

    out: dict[str, Any] = {"bootstrap": {}, "read_rows": {}}
    for n in stat_n:
        for statistic in STATISTICS:
            task = {"what": "bootstrap", "n": n, "statistic": statistic}
            out["bootstrap"][f"{statistic} n={n}"] = {"new": in_child(task)}
    for n in mean_n:
        out["bootstrap"][f"mean n={n}"] = {"new": in_child({"what": "bootstrap", "n": n, "statistic": "mean"})}
    tmp = Path(tempfile.mkdtemp())
    try:
        tables = {n: summary_table(tmp / f"rows{n}", n) for n in sorted(set(read_rows))}
        for n, table in tables.items():
            out["read_rows"][f"rows={n}"] = {"new": in_child({"what": "read_rows", "path": str(table)})}
        table = tables[rows] if rows in tables else summary_table(tmp / "summary", rows)
        out["summary"] = {f"rows={rows}": in_child({"what": "summary", "path": str(table)})}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def measure_summary(args: argparse.Namespace) -> dict:
    """The summary part's record: ``{"summary": rows}``."""
    sizes = (tuple(args.summary_n), tuple(args.summary_mean_n), tuple(args.summary_read_rows))
    return {"summary": bench_summary(args.summary_rows, *sizes)}


def show_summary(results: dict) -> None:
    """The summary part's table: every measurement of a row (a summary row is its one measurement)."""
    res = results["summary"]
    print(f"\n{'summary part':34s} {'impl':>5s} {'wall s':>8s} {'cpu s':>8s} {'peak MB':>8s} {'added MB':>9s}")
    for section in ("bootstrap", "read_rows", "summary"):
        for key, row in res.get(section, {}).items():
            measured = {"new": row} if section == "summary" else {k: m for k, m in row.items() if isinstance(m, dict)}
            for impl, m in measured.items():
                if "error" in m:
                    print(f"{section + ' ' + key:34s} {impl:>5s} error: {m['error']}")
                    continue
                print(
                    f"{section + ' ' + key:34s} {impl:>5s} {m['wall_s']:8.2f} {m['cpu_s']:8.2f} "
                    f"{m['peak_rss_mb']:8.0f} {m['added_peak_mb']:9.0f}"
                )
