import dataclasses
import csv
import json

import numpy as np
import pytest

import agents
import agents.pid
from nmpc_gym.evaluation.scenario import tracking_env
from experiments.cli import sweep_main
from nmpc_gym.evaluation.spec import Variant
from nmpc_gym.evaluation.study import Study, Sweep, parse_values
from nmpc_gym.evaluation.study_report import Curve, coordinate, crossings, deadline_points

VDP = "nmpc_gym/VanDerPol-v1"


def test_values_ranges_and_lists():
    assert parse_values("mismatch", "0.5:2.0:3") == (0.5, 1.0, 2.0)  # geometric for factors
    assert parse_values("noise", "0:0.02:3") == (0.0, 0.01, 0.02)  # linear otherwise
    assert parse_values("dt", [0.02, 0.01]) == (0.02, 0.01)
    for bad in ("0.5:2", "a:b:3", "1:2:1", [], ["x"], [float("nan")]):
        with pytest.raises(ValueError, match="sweep values must be"):
            parse_values("noise", bad)
    with pytest.raises(ValueError, match="factors must be > 0"):
        parse_values("plant", "0:2:3")


def test_sweep_arguments_name_the_valid_choices():
    assert Sweep.parse("m2=0.5:2.0:3") == Sweep("mismatch", (0.5, 1.0, 2.0), "m2")
    assert Sweep.parse("plant.mu=0.7,1.3") == Sweep("plant", (0.7, 1.3), "mu")
    assert Sweep.parse("dt=0.02,0.01").variable == "dt"
    with pytest.raises(ValueError, match="VARIABLE=VALUES"):
        Sweep.parse("dt")
    with pytest.raises(ValueError, match=r"unknown sweep variable 'speed'; valid: \['mismatch', 'plant', 'dt'"):
        Sweep("speed", (1.0,))
    with pytest.raises(ValueError, match="field= applies to"):
        Sweep("dt", (0.01,), "m2")
    with pytest.raises(ValueError, match="dt values must be > 0"):
        Sweep("dt", (0.0,))


def test_study_file_round_trips_and_refuses_unknown_keys(tmp_path):
    study = Study(
        envs=(VDP,),
        agents=("nmpc", "pid"),
        references=("sine",),
        seeds=(0, 1),
        sweeps=(Sweep("mismatch", "0.5:2:3", "mu"), Sweep("latency", (0.0, 0.01))),
        duration=2.0,
    )
    path = tmp_path / "s.toml"
    path.write_text(study.to_toml())
    assert Study.from_toml(path) == study
    path.write_text("speed = 3\n" + study.to_toml())
    with pytest.raises(ValueError, match=r"unknown study key\(s\) \['speed'\]"):
        Study.from_toml(path)
    with pytest.raises(ValueError, match="each variable is swept once"):
        Study(
            envs=(VDP,),
            agents=("pid",),
            references=("sine",),
            seeds=(0,),
            sweeps=(Sweep("noise", (0.0,)), Sweep("noise", (0.1,))),
        )


def test_specs_follow_what_each_agent_is():
    study = Study(
        envs=(VDP,),
        agents=("nmpc", "pid", "sac"),
        references=("sine",),
        seeds=(0,),
        sweeps=(Sweep("mismatch", (0.5, 1.0, 2.0)), Sweep("plant", (0.7, 1.0)), Sweep("dt", (0.01, 0.005))),
    )
    specs = study.variants(agents)
    names = [s.name for s in specs]
    assert names[:3] == ["nmpc", "pid", "sac"]  # the shared nominal point
    assert "nmpc model x0.5" in names and not any(n.startswith(("pid model", "sac model")) for n in names)
    assert {"nmpc plant None x0.7", "pid plant None x0.7", "sac plant None x0.7"} <= set(names)
    dt_specs = [s for s in specs if s.dt is not None]
    assert {s.agent for s in dt_specs} == {"nmpc", "pid"}  # trained policies are tied to their period
    nmpc_fast = next(s for s in dt_specs if s.agent == "nmpc")
    # the prediction horizon is set in seconds by agents.make at the variant's dt; the other spans are scaled
    assert "horizon" not in dict(nmpc_fast.options) and dict(nmpc_fast.options)["limit_horizon"] == 2 * 40
    fast = tracking_env(VDP, dt=0.005).task
    assert agents.plant_horizon("nmpc", fast) == round(agents.default_horizon_s("nmpc", fast.plant) / 0.005)
    for s in specs:  # every spec lies on exactly its own sweep's axis (the nominal on all of them)
        on = [sw.variable for sw in study.sweeps if coordinate(s, sw, study.nominal(sw.variable)) is not None]
        expected = 3 if s == Variant(s.agent) else 1
        assert len(on) == expected, (s, on)


def test_crossings_and_deadlines_on_hand_made_curves():
    a = Curve("a", x=[1.0, 2.0, 4.0], mean=[1.0, 2.0, 3.0])
    b = Curve("b", x=[1.0, 2.0, 4.0], mean=[2.0, 2.5, 2.0])
    ((x, text),) = crossings(a, b, log_x=False)
    assert text == "b overtakes a" and x == pytest.approx(2 + 2 * 0.5 / 1.5)  # a - b: -0.5 at 2, +1 at 4
    ((xl, _),) = crossings(a, b, log_x=True)
    assert xl == pytest.approx(np.exp(np.log(2) + np.log(2) / 3))
    flat = Curve("pid", x=[1.0], mean=[1.5], flat=True)
    ((xf, tf),) = crossings(a, flat, log_x=False)
    assert xf == pytest.approx(1.5) and tf == "pid overtakes a"
    assert crossings(Curve("c", x=[1.0, 2.0], mean=[1.0, 1.0]), Curve("d", x=[1.0, 2.0], mean=[2.0, 3.0]), False) == []
    # a crossing of the means that one bad seed makes: the medians do not cross (the page says so)
    tail = Curve("t", x=[1.0, 2.0], mean=[1.0, 3.0], median=[1.0, 1.0])
    flat2 = Curve("f", x=[1.0, 2.0], mean=[2.0, 2.0], median=[2.0, 2.0])
    assert crossings(tail, flat2, False) == [(1.5, "f overtakes t")] and crossings(tail, flat2, False, "median") == []
    dt = Curve("mpc", x=[0.001, 0.002, 0.01], ct_p95_ms=[1.5, 1.2, 1.0])
    assert deadline_points(dt) == (0.002, 0.001)


def test_sweep_command_runs_resumes_and_reports(tmp_path, capsys, monkeypatch):
    # nMPC at its config's 0.2 s, where the numbers below were measured (at Van der Pol's 0.5 s default 30 ms of
    # latency do not hurt it: 0.114 -> 0.112); --workers 1 runs in this process
    monkeypatch.setattr(agents, "plant_horizon", lambda name, task: agents.default_horizon(name))
    # the naive agents (no estimator, no delay compensation, no derivative filter: by default nMPC compensates the
    # declared latency and PID filters its derivative, and the sweep's crossing below needs agents that do not;
    # tests/test_observer.py and tests/test_sensing.py cover those defaults)
    monkeypatch.setattr(agents, "attach_observer", lambda *args: None)
    monkeypatch.setattr(agents.pid, "DERIVATIVE_CUTOFF", 0.0)
    out = tmp_path / "sweep"
    argv = [
        "--envs",
        VDP,
        "--agents",
        "nmpc",
        "pid",
        "--references",
        "sine_fixed",
        "--seeds",
        "0",
        "1",
        "--sweep",
        "mu=0.5,2.0",
        "plant.mu=0.7,1.3",
        "latency=0,0.03",
        "dt=0.02,0.01",
        "--duration",
        "2",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert sweep_main(argv) == 0
    text = capsys.readouterr().out
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    # nominal (2 agents) + mismatch (nmpc x2) + plant (2 x 2) + latency (2) + dt (2), x 2 seeds
    assert len(rows) == (2 + 2 + 4 + 2 + 2) * 2
    for name in ("mismatch_mu", "plant_mu", "latency", "dt"):
        assert (out / "sweeps" / f"VanDerPol-v1_{name}.png").is_file()
    data = json.loads((out / "sweeps.json").read_text())[VDP]
    lat = {c["agent"]: c for c in data["latency"]["curves"]}
    # 3 periods late hurts the naive MPC: measured nRMSE 0.0797 -> 1.134 (x 14.2), threshold x 10; PID barely moves
    # (0.768 -> 0.750: within 5 %)
    assert lat["nmpc"]["mean"][1] > 10 * lat["nmpc"]["mean"][0], lat["nmpc"]["mean"]
    assert lat["pid"]["mean"][1] == pytest.approx(lat["pid"]["mean"][0], rel=0.05), lat["pid"]["mean"]
    plant = {c["agent"]: c for c in data["plant_mu"]["curves"]}
    assert plant["pid"]["x"] == [0.7, 1.0, 1.3] and not plant["pid"]["flat"]
    assert {c["agent"]: c["flat"] for c in data["mismatch_mu"]["curves"]} == {"nmpc": False, "pid": True}
    assert set(data["dt"]["deadlines"]) == {"nmpc", "pid"}
    assert "No curves cross within the swept range" in text  # mismatch: nMPC beats PID everywhere
    # 30 ms of latency costs nMPC more than PID: exactly one break-even, PID overtaking nMPC; linear
    # interpolation of the two points puts it at latency 0.0192 s (measured), asserted in [0.015, 0.025]
    cross = data["latency"]["crossings"]
    assert [c["event"] for c in cross] == ["pid overtakes nmpc"], cross
    assert 0.015 <= cross[0]["x"] <= 0.025, cross
    assert "pid overtakes nmpc at latency ≈ 0.019" in text  # and the page reports it
    assert all(data[name]["crossings"] == [] for name in ("mismatch_mu", "plant_mu", "dt")), data
    assert (out / "study.toml").is_file()
    assert sweep_main(["--study", str(out / "study.toml"), "--out", str(out), "--workers", "1"]) == 0  # resumes
    assert len(list(csv.DictReader(open(out / "metrics.csv")))) == len(rows)
    capsys.readouterr()
    assert sweep_main(["--study", str(out / "study.toml"), "--seeds", "3", "--out", str(out)]) == 2
    assert "do not also give ['--seeds']" in capsys.readouterr().err
    other = ["--envs", VDP, "--agents", "pid", "--sweep", "noise=0,0.1", "--out", str(out)]
    assert sweep_main(other) == 2
    assert "holds another study" in capsys.readouterr().err


def test_dt_sweep_runs_each_agent_at_its_period_with_horizons_in_seconds(tmp_path):
    from nmpc_gym.evaluation.spec import EvalConfig
    from nmpc_gym.evaluation.scenario import make_env

    spec = Variant("nmpc", options=tuple(agents.horizon_options("nmpc", 2.0).items()), dt=0.005)
    env = make_env(VDP, "sine", spec, EvalConfig(envs=(VDP,), references=("sine",), seeds=(0,), variants=(spec,)))
    u = env.unwrapped
    assert u.dt == 0.005 and u.task.preview == 200 and u.task.substeps == 1  # v1's 1 s preview, 5 ms sub-steps
    agent = agents.make("nmpc", env, **dict(spec.options))
    seconds = agents.default_horizon_s("nmpc", u.plant)
    assert agent.plan.N * 0.005 == pytest.approx(seconds) and seconds == 0.5  # Van der Pol's 0.5 s, in seconds
    assert agent.limits.limit_horizon == 2 * 40  # the other spans scaled by horizon_options


@pytest.mark.slow
def test_results_page_pipeline_in_smoke_mode(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [
            sys.executable,
            str(root / "scripts" / "results.py"),
            "--smoke",
            "--workers",
            "2",
            "--runs",
            str(tmp_path / "runs"),
            "--docs",
            str(tmp_path / "docs"),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    page = (tmp_path / "docs" / "results.md").read_text()
    assert page.startswith("# Results (SMOKE RUN") and "## 6. RL against MPC: the targets" in page
    assert "| TwoLinkArm-v0 | ppo_residual | random: better than its base (PID) |" in page
    assert "### PPO across training seeds" in page and "| VanDerPol-v1 | sine | 3 |" in page
    for name in (
        "frontier.png",
        "TwoLinkArm-v0_plant.png",
        "VanDerPol-v1_dt.png",
        "InvertedPendulum-v0_irregular.png",
        "rl_learning_curves.png",
    ):
        assert (tmp_path / "docs" / "results" / name).is_file() and f"results/{name}" in page


def test_horizon_sweep_maps_seconds_to_each_agents_option_and_covers_it_with_the_preview():
    study = Study(
        envs=(VDP,),
        agents=("nmpc", "pidnmpc", "gnmpc", "pid"),
        references=("sine",),
        seeds=(0,),
        sweeps=(Sweep("horizon", (0.1, 0.2, 0.5, 1.5)),),
    )
    specs = study.variants(agents)
    by = {(s.agent, dict(s.options).get("horizon")): s for s in specs}
    assert ("pid", None) in by and not any(s.agent == "pid" and s.options for s in specs)  # no horizon: nominal only
    # a study that sweeps only the horizon sets it explicitly at every point (the default differs between plants):
    # no separate nominal run of an agent with a horizon
    assert ("nmpc", 20) in by and ("nmpc", None) not in by and ("gnmpc", None) not in by
    assert len(specs) == 1 + 3 * 4
    assert by[("nmpc", 10)].preview is None and by[("nmpc", 50)].preview is None  # the env's 100 covers 0.5 s
    assert by[("gnmpc", 150)].preview == 150 and by[("pidnmpc", 150)].preview == 150  # 1.5 s needs a longer one
    sw = study.sweeps[0]
    for s in specs:
        x = coordinate(s, sw, 0.123, dt=0.01)
        if s.options:
            assert x == pytest.approx(dict(s.options)["horizon"] * 0.01)
        else:
            assert x == 0.123  # the nominal point: the caller gives each agent's own default
    vdp = tracking_env(VDP).task.plant
    assert study.nominal_horizon("gnmpc", agents, VDP) == agents.default_horizon_s("gnmpc", vdp)
    assert study.nominal_horizon("pid", agents, VDP) is None
    # with another sweep beside it, the nominal point is run (at each plant's default horizon)
    both = dataclasses.replace(study, sweeps=(*study.sweeps, Sweep("plant", (0.7, 1.0))))
    assert Variant("nmpc") in both.variants(agents)
    # the horizon spec's env gets the preview, and the agent its horizon
    from nmpc_gym.evaluation.spec import EvalConfig
    from nmpc_gym.evaluation.scenario import make_env

    spec = by[("gnmpc", 150)]
    env = make_env(VDP, "sine", spec, EvalConfig(envs=(VDP,), references=("sine",), seeds=(0,), variants=(spec,)))
    assert env.unwrapped.task.preview == 150
    assert agents.make("gnmpc", env, **dict(spec.options)).cfg.horizon == 150


def test_horizon_values_are_validated_with_the_valid_choices():
    with pytest.raises(ValueError, match=r"horizon values must be > 0, got \[0.0\]"):
        Sweep("horizon", (0.0, 0.2))
    bad = Study(envs=(VDP,), agents=("nmpc",), references=("sine",), seeds=(0,), sweeps=(Sweep("horizon", (0.255,)),))
    with pytest.raises(ValueError, match=r"value 0.255 for agent 'nmpc'.*not a whole number.*e.g. 0.25 or 0.26"):
        bad.variants(agents)
    short = Study(envs=(VDP,), agents=("nmpc",), references=("sine",), seeds=(0,), sweeps=(Sweep("horizon", (0.004,)),))
    with pytest.raises(ValueError, match=r"shorter than one control period \(dt = 0.01 s\)"):
        short.variants(agents)
    none = Study(
        envs=(VDP,), agents=("pid", "zero"), references=("sine",), seeds=(0,), sweeps=(Sweep("horizon", (0.5,)),)
    )
    with pytest.raises(ValueError, match=r"needs an agent with a prediction horizon; none of \['pid', 'zero'\]"):
        none.variants(agents)
    with pytest.raises(ValueError, match=r"agent 'pid' has no prediction horizon; the horizon applies to \['nmpc'"):
        agents.horizon_at("pid", 0.5, 0.01)
    assert agents.horizon_at("snmpc", 0.5, 0.01) == {"horizon": 50} and agents.default_horizon("rti") == 30
    assert Sweep.parse("horizon=0.1,0.3").values == (0.1, 0.3)


def test_horizon_sweep_runs_and_reports_tails_and_compute(tmp_path):
    out = tmp_path / "h"
    argv = [
        "--envs",
        VDP,
        "--agents",
        "nmpc",
        "pid",
        "--references",
        "sine_fixed",
        "--seeds",
        "0",
        "1",
        "--sweep",
        "horizon=0.1,1.2",
        "--duration",
        "1",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert sweep_main(argv) == 0
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == (1 + 2) * 2  # nominal pid, nmpc at 0.1 s and 1.2 s (preview 120; no nominal run), 2 seeds
    assert {r["variant"] for r in rows} == {"pid", "nmpc horizon=10", "nmpc horizon=120 preview 120"}
    (curve,) = json.loads((out / "sweeps.json").read_text())[VDP]["horizon"]["curves"]  # pid has no horizon
    assert curve["agent"] == "nmpc" and curve["x"] == [0.1, 1.2]
    assert len(curve["median"]) == 2 and len(curve["share_above_3x_median"]) == 2 and all(curve["ct_p50_ms"])
    text = (out / "sweeps.md").read_text()
    assert "### horizon: prediction horizon [s]" in text and "act() p50 [ms]" in text and "share of episodes" in text
