import csv
import json
import re

import gymnasium as gym
import numpy as np
import pytest

import agents
from experiments.cli import evaluate_main
from nmpc_gym.evaluation import Agent
from nmpc_gym.evaluation.episode import Episode, rollout
from nmpc_gym.evaluation.report import read_rows
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.run_directory import RunDirectoryError

VDP, ARM = "nmpc_gym/VanDerPol-v1", "nmpc_gym/TwoLinkArm-v0"


def small_config(**kw):
    base = dict(
        envs=(VDP,),
        references=("step_fixed",),
        seeds=(0, 1),
        variants=(Variant("pid"), Variant("snmpc")),
        duration=0.3,
    )
    base.update(kw)
    return EvalConfig(**base)


def flaky_factory(name, env, model_params=None, **options):
    """agents.make, except that "zero" agents fail on seed 1 in the middle of the episode."""
    agent = agents.make(name, env, model_params=model_params, **options)
    if name == "zero":
        real = agent.act

        def act(obs):
            if env.unwrapped.np_random_seed == 1 and env.unwrapped._k == 5:
                raise RuntimeError("boom")
            return real(obs)

        agent.act = act
    return agent


def test_rollout_records_the_episode():
    env = gym.make(ARM, reference="irregular_fixed", duration=0.2)
    agent = agents.make("nmpc", env)
    assert isinstance(agent, Agent)
    ep = rollout(env, agent, seed=3)
    assert ep.states.shape == (21, 4) and ep.actions.shape == (20, 2) and ep.outputs.shape == (21, 2)
    np.testing.assert_array_equal(ep.outputs, ep.states[:, :2])
    assert ep.times[-1] == pytest.approx(0.2) and not ep.terminated
    assert np.all(ep.compute_times > 0) and not ep.fallbacks.any()
    again = rollout(env, agents.make("nmpc", env), seed=3)
    assert again.states.tobytes() == ep.states.tobytes()


def test_episode_save_load_round_trip(tmp_path):
    env = gym.make(VDP, duration=0.1)
    ep = rollout(env, agents.make("pid", env), seed=0)
    ep.save(tmp_path / "e.npz")
    back = Episode.load(tmp_path / "e.npz")
    for name in ("states", "actions", "compute_times", "fallbacks"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ep, name))
    assert back.terminated is False and back.dt == ep.dt


def test_evaluate_writes_results_and_resumes(tmp_path):
    out = tmp_path / "run"
    cfg = small_config()
    seen = []
    rows = evaluate(cfg, out, agents.make, progress=seen.append)
    assert len(rows) == 4 and len(seen) == 4
    meta = json.loads((out / "run.json").read_text())
    assert meta["config"]["seeds"] == [0, 1] and "numpy" in meta["versions"] and "commit" in meta["git"]
    assert len(list((out / "episodes").glob("*.npz"))) == 4
    first = (out / "metrics.csv").read_text()
    # a rerun of the same configuration redoes nothing
    seen.clear()
    evaluate(cfg, out, agents.make, progress=seen.append)
    assert all(s.get("skipped") for s in seen) and (out / "metrics.csv").read_text() == first
    # an episode file whose row was lost (interrupted write) is recovered without re-running
    lines = first.splitlines(keepends=True)
    (out / "metrics.csv").write_text("".join(lines[:-1]))
    seen.clear()
    evaluate(cfg, out, agents.make, progress=seen.append)
    assert sum(not s.get("skipped") for s in seen) == 1 and len(read_rows(out)) == 4


def test_failing_episode_is_recorded_and_others_go_on(tmp_path):
    cfg = small_config(variants=(Variant("zero"), Variant("pid")))
    rows = evaluate(cfg, tmp_path / "run", flaky_factory, workers=2)
    failed = [r for r in rows if r["failed"]]
    assert len(rows) == 4 and len(failed) == 1 and "boom" in failed[0]["error"]
    assert failed[0]["variant"] == "zero" and failed[0]["seed"] == "1"


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(envs=("nmpc_gym/Nope-v0",)), "unknown env"),
        (dict(references=("spiral",)), "unknown reference"),
        (dict(variants=(Variant("nmpc", options=(("horizn", 3),)),)), "unknown option"),
        (dict(variants=(Variant("mpc"),)), "unknown agent"),
        (dict(seeds=()), "at least one"),
    ],
)
def test_bad_names_fail_before_anything_is_written(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        evaluate(small_config(**kw), tmp_path / "run", agents.make)
    assert not (tmp_path / "run").exists()


def test_corrupted_or_foreign_run_directories_are_refused_untouched(tmp_path):
    out = tmp_path / "run"
    evaluate(small_config(), out, agents.make)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(RunDirectoryError, match="another configuration"):
        evaluate(small_config(seeds=(0, 1, 2)), out, agents.make)
    (out / "metrics.csv").write_bytes(before["metrics.csv"] + b"VanDerPol,partial")
    with pytest.raises(RunDirectoryError, match="partial line"):
        evaluate(small_config(), out, agents.make)
    (out / "metrics.csv").write_bytes(before["metrics.csv"])
    (out / "run.json").write_text("{not json")
    with pytest.raises(RunDirectoryError, match="corrupted"):
        evaluate(small_config(), out, agents.make)
    (out / "run.json").write_bytes(before["run.json"])
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RunDirectoryError, match="not a run directory"):
        evaluate(small_config(), other, agents.make)
    assert (other / "notes.txt").read_text() == "mine"
    after = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before


def test_unwritable_out_gives_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RunDirectoryError, match="cannot write"):
        evaluate(small_config(), blocker / "run", agents.make)


def test_command_line_runs_the_matrix_and_reports(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = [
        "--envs",
        VDP,
        ARM,
        "--agents",
        "nmpc",
        "pid",
        "--references",
        "step_fixed",
        "irregular_fixed",
        "--seeds",
        "0",
        "--mismatch",
        "1.0",
        "1.2",
        "--duration",
        "0.6",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert evaluate_main(argv) == 0
    text = capsys.readouterr().out
    assert "nmpc model x1.2" in text and "Compute time" in text
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 2 * 2 * 3  # envs x references x (nmpc, nmpc x1.2, pid)
    assert {r["variant"] for r in rows} == {"nmpc", "nmpc model x1.2", "pid"}
    assert (out / "summary.md").is_file() and (out / "figures" / "compute_time.png").is_file()
    assert (out / "figures" / "TwoLinkArm-v0_irregular_fixed.png").is_file()
    assert (out / "figures" / "frontier.png").is_file()
    assert "![quality-compute frontier](figures/frontier.png)" in (out / "summary.md").read_text()
    assert evaluate_main(argv) == 0  # resumes: nothing left to do
    assert len(list(csv.DictReader(open(out / "metrics.csv")))) == 12


def test_command_line_bad_input(tmp_path, capsys):
    assert evaluate_main(["--agents", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "valid" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert evaluate_main(["--references", "zigzag", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "y").exists()


def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    cfg = small_config(envs=(VDP, ARM), variants=(Variant("nmpc"), Variant("pidnmpc")), duration=1.0)
    one = {(r["variant"], r["env"], r["seed"]): r for r in evaluate(cfg, tmp_path / "a", agents.make, workers=1)}
    two = {(r["variant"], r["env"], r["seed"]): r for r in evaluate(cfg, tmp_path / "b", agents.make, workers=2)}
    cols = [c for c in next(iter(one.values())) if not c.startswith("ct_") and c != "deadline_misses"]
    assert one.keys() == two.keys()
    assert all(one[k][c] == two[k][c] for k in one for c in cols)


def test_frontier_points_average_seeds_then_references_geometrically_and_take_the_median_compute_time():
    from nmpc_gym.evaluation.report import frontier_points

    def row(agent, ref, nrmse, ct):
        return {"env": VDP, "variant": agent, "reference": ref, "nrmse_worst": str(nrmse), "ct_p50_ms": str(ct)}

    rows = [
        row("a", "sine_fixed", 0.1, 1.0),
        row("a", "sine_fixed", 0.3, 3.0),
        row("a", "irregular_fixed", 0.4, 2.0),
        row("a", "step_fixed", "nan", 5.0),
        row("b", "sine_fixed", 1.0, 0.1),
    ]
    pts = frontier_points(rows)[VDP]
    ct, mean, lo, hi = pts["a"]
    assert ct == 2.5 and mean == pytest.approx(np.sqrt(0.2 * 0.4)) and (lo, hi) == (pytest.approx(0.2), 0.4)
    assert pts["b"] == (0.1, 1.0, 1.0, 1.0)


def test_latency_in_the_harness(tmp_path):
    # nMPC at 0.2 s, where 20 ms of latency matter (at Van der Pol's 0.5 s default they hardly do: 0.251 -> 0.247)
    # the naive agent (no estimator, no delay compensation): by default nMPC compensates a declared latency
    nmpc = Variant("nmpc", options=(("horizon", 20), ("estimator", "none"), ("delay_compensation", 0.0)))
    base = dict(envs=(VDP,), references=("sine_fixed",), seeds=(0,), variants=(nmpc,), duration=1.0)
    conditions = {"0": {}, "late": {"latency": 0.02}, "measured": {"measured_latency": True}}
    rows = {
        name: evaluate(EvalConfig(**kw, **base), tmp_path / name, agents.make)[0] for name, kw in conditions.items()
    }
    # 2 periods late: measured nRMSE 0.330 -> 1.116 (x 3.38; fixed latency is bit-reproducible), threshold x 2.7;
    # the "measured" latency depends on the machine's act() times and gets no quality assert
    late, on_time = float(rows["late"]["nrmse_worst"]), float(rows["0"]["nrmse_worst"])
    assert late > 2.7 * on_time, (late, on_time)
    assert json.loads((tmp_path / "measured" / "run.json").read_text())["bit_reproducible"] is False
    assert json.loads((tmp_path / "0" / "run.json").read_text())["bit_reproducible"] is True
    for bad in (-0.001, float("inf"), "0.003", "fixed:-1", "fixed:x", "late"):
        with pytest.raises(ValueError, match="latency must be"):
            evaluate(EvalConfig(latency=bad, **base), tmp_path / "bad", agents.make)
    with pytest.raises(ValueError, match="measured_latency=True .* replaces a fixed latency"):
        EvalConfig(latency=0.01, measured_latency=True, **base)


def test_summary_reports_bootstrap_confidence_intervals():
    from nmpc_gym.evaluation.report import summary_markdown

    rows = [
        {
            "env": VDP,
            "variant": "a",
            "reference": "sine",
            "failed": False,
            "diverged": "False",
            "nrmse_worst": str(v),
            "rmse_worst": "0.1",
            "max_error_0": "0.2",
            "effort_0": "1.0",
            "ct_p50_ms": "0.1",
            "ct_p95_ms": "0.2",
            "ct_max_ms": "0.3",
            "deadline_misses": "0",
        }
        for v in (0.10, 0.20, 0.40, 0.35, 0.15)
    ]
    text = summary_markdown(rows)
    line = next(x for x in text.splitlines() if x.startswith("| a |"))
    mean, lo, hi = re.match(r"\| a \| ([\d.]+) \[([\d.]+), ([\d.]+)\]", line).groups()
    assert float(mean) == pytest.approx(0.24, abs=1e-3) and 0.1 <= float(lo) < 0.24 < float(hi) <= 0.4
    assert "95 % bootstrap" in text
