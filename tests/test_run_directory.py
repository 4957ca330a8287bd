"""Run directories under concurrent use: the lock (two real processes), stale locks, repeated and unknown rows."""

import csv
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import pytest

import agents
import nmpc_gym  # noqa: F401
from nmpc_gym.evaluation.report import read_rows
from nmpc_gym.evaluation.run_directory import RunDirectory, RunDirectoryError, StaleLockWarning
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.spec import EvalConfig, Variant

ROOT = Path(__file__).resolve().parents[1]
VDP = "nmpc_gym/VanDerPol-v1"
CONFIG = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(0, 1), variants=(Variant("pid"),), duration=0.1)
CONFIG_SRC = (
    "EvalConfig(envs=('nmpc_gym/VanDerPol-v1',), references=('step_fixed',), seeds=(0, 1), "
    "variants=(Variant('pid'),), duration=0.1)"
)


def holder(run: Path) -> subprocess.Popen:
    """A second process that opens ``run`` and holds it until killed."""
    code = textwrap.dedent(f"""
        import sys, time
        import nmpc_gym
        from nmpc_gym.evaluation.run_directory import RunDirectory
        from nmpc_gym.evaluation.spec import EvalConfig, Variant
        rd = RunDirectory.open({str(run)!r}, {CONFIG_SRC})
        print("holding", flush=True)
        time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout.readline().strip() == "holding"
    return proc


def snapshot(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def never(*args, **kwargs):
    raise AssertionError("the refused run built an agent")


def test_second_process_refuses_at_once_naming_the_holder(tmp_path):
    run = tmp_path / "run"
    evaluate(CONFIG, run, agents.make)
    before = snapshot(run)
    proc = holder(run)
    try:
        with pytest.raises(RunDirectoryError, match=f"in use by another run: pid {proc.pid} on host "):
            evaluate(CONFIG, run, never)  # refused before validation builds any agent
        with pytest.raises(RunDirectoryError, match=socket.gethostname()):
            RunDirectory.open(run, CONFIG)
        assert snapshot(run) == before | {".lock": (run / ".lock").read_bytes()}  # only the holder's lock file
    finally:
        proc.kill()
        proc.wait()
    # negative control: with the holder gone (killed, its lock released by the kernel), the run reopens
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = evaluate(CONFIG, run, agents.make)
    assert len(rows) == 2
    assert [w for w in caught if issubclass(w.category, StaleLockWarning)], "a stale lock is taken over with a message"
    assert f"pid {proc.pid}" in str([w.message for w in caught if issubclass(w.category, StaleLockWarning)][0])
    assert (run / ".lock").read_text() == ""  # a clean end leaves no holder named


def test_stale_lock_of_a_killed_evaluate_is_taken_over(tmp_path):
    run = tmp_path / "run"
    proc = holder(run)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with pytest.warns(StaleLockWarning, match=rf"taking over the lock of pid {proc.pid} on host .* no longer running"):
        with RunDirectory.open(run, CONFIG) as rd:
            assert rd.done == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", StaleLockWarning)  # released cleanly: no warning the next time
        RunDirectory.open(run, CONFIG).close()


def test_two_concurrent_evaluate_commands(tmp_path):
    """Two evaluate commands on one --out started half a second apart (Van der Pol, pid + nmpc, step + sine,
    40 seeds). The second refuses at once; the first is then killed
    mid-run and a third takes its stale lock over and finishes: every episode once, none twice. (40 seeds: with
    the numba cache warm the first ran 12 seeds' 48 episodes within the second's start-up, and was no longer
    mid-run when killed.)"""
    seeds = 40
    run = tmp_path / "run"
    cmd = [sys.executable, "scripts/evaluate.py", "--envs", VDP, "--agents", "pid", "nmpc", "--references",
           "step", "sine", "--seeds", *map(str, range(seeds)), "--workers", "1", "--out", str(run),
           "--no-figures"]  # fmt: skip
    first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while not (run / ".lock").is_file() or not (run / ".lock").read_text():
            assert first.poll() is None, first.communicate()
            time.sleep(0.05)
        time.sleep(0.5)
        second = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        assert first.poll() is None, "the first run ended before the second started: the test proves nothing"
    finally:
        first.kill()
        first.wait()
    assert second.returncode != 0
    assert f"in use by another run: pid {first.pid} on host {socket.gethostname()}" in second.stderr
    assert "Traceback" not in second.stderr and "episodes:" not in second.stderr  # refused before running any
    third = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert third.returncode == 0, third.stderr[-2000:]
    assert f"taking over the lock of pid {first.pid}" in third.stderr
    with open(run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    n = 2 * 2 * seeds
    assert len(rows) == n and len({(r["variant"], r["reference"], r["seed"]) for r in rows}) == n


def test_repeated_or_unknown_rows_are_refused_not_summarised(tmp_path):
    run = tmp_path / "run"
    evaluate(CONFIG, run, agents.make)
    text = (run / "metrics.csv").read_text()
    lines = text.splitlines(keepends=True)
    (run / "metrics.csv").write_text(text + lines[1])  # the first episode's row twice
    with pytest.raises(RunDirectoryError, match="line 4 repeats the episode VanDerPol-v1__step_fixed__s0__pid"):
        evaluate(CONFIG, run, agents.make)
    with pytest.raises(RunDirectoryError, match="repeats the episode"):
        read_rows(run)
    (run / "metrics.csv").write_text(lines[0] + lines[1].replace(",0,", ",7,", 1) + lines[2])
    with pytest.raises(RunDirectoryError, match="line 2 is an episode .*s7.* not in this run's configuration"):
        evaluate(CONFIG, run, agents.make)
    (run / "metrics.csv").write_text(text)  # negative control: the rows as written reopen and summarise
    assert len(evaluate(CONFIG, run, agents.make)) == 2 and len(read_rows(run)) == 2


def test_forget_drops_an_agents_episodes_and_the_rerun_repeats_only_them(tmp_path):
    from nmpc_gym.evaluation.run_directory import forget

    config = EvalConfig(
        envs=(VDP,), references=("step_fixed",), seeds=(0, 1), variants=(Variant("pid"), Variant("zero")), duration=0.1
    )
    run = tmp_path / "run"
    before = {(r["variant"], r["seed"]): r["rmse_worst"] for r in evaluate(config, run, agents.make)}
    files = snapshot(run)
    assert forget(run, {"nmpc"}) == 0 and snapshot(run) == files  # negative control: nothing of it there
    assert forget(run, {"zero"}) == 2
    assert {r["variant"] for r in read_rows(run)} == {"pid"}
    assert not list((run / "episodes").glob("*zero*")) and len(list((run / "episodes").glob("*pid*"))) == 2
    ran = []
    after = evaluate(config, run, agents.make, progress=lambda row: ran.append(row.get("variant", "skipped")))
    assert sorted(ran) == ["skipped", "skipped", "zero", "zero"]  # only the forgotten episodes ran again
    assert {(r["variant"], r["seed"]): r["rmse_worst"] for r in after} == before
    held = tmp_path / "held"
    evaluate(CONFIG, held, agents.make)
    files = snapshot(held)
    proc = holder(held)
    try:
        with pytest.raises(RunDirectoryError):  # a run in use is not edited
            forget(held, {"pid"})
        changed = {k for k in snapshot(held) if snapshot(held)[k] != files.get(k)}
        assert changed == {".lock"}  # the holder's lock alone: metrics.csv and the episodes untouched
    finally:
        proc.kill()
        proc.wait()
