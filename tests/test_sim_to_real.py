"""The sim-to-real study (experiments/sim_to_real.py): its configurations build real envs, and its tables read the
rows as the page says (ratios per seed, survival bounds), on rows written here."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import pytest

from experiments import sim_to_real as s2r
from nmpc_gym.references import FAMILIES


def test_every_variant_of_the_study_builds_its_env():
    configs = s2r.parts(smoke=False)
    assert {k.split("_")[0] for k in configs} >= {"ideal", "rig", "effects", "sweeps", "fixes", "snmpc"}
    for name, config in configs.items():
        assert len(config.seeds) >= (10 if name.startswith(("ideal", "rig", "fixes", "snmpc", "rl")) else 3)
        seen = set()
        for v in config.variants:
            options = dict(v.env_options)
            key = json.dumps(options, sort_keys=True)
            if key in seen:
                continue
            seen.add(key)
            env = gym.make(config.envs[0], **options)  # the realism dicts resolve (bad ones raise here)
            if "realism" in options:
                assert env.unwrapped.rig_plan is not None, v.name
    effects = s2r.parts(smoke=False)["effects_arm"]
    assert {v.name.split(" | ")[1] for v in effects.variants} >= {"latency", "velocity estimate", "flexible joint"}
    # the pendulum's rig has no armature range: no armature row (it would be the ideal env)
    assert "armature" not in {v.name.split(" | ")[1] for v in s2r.parts(smoke=False)["effects_pendulum"].variants}


def row(agent: str, ref: str, seed: int, error: float, tv: float, label: str | None = None) -> dict[str, str]:
    spec = {"agent": agent, **({"label": label} if label else {})}
    cell = "" if not math.isfinite(error) else str(error)
    return {"variant": agent, "reference": ref, "seed": str(seed), "spec": json.dumps(spec), "failed": False,
            "diverged": "False", "rmse_worst": cell, "nrmse_worst": cell, "steps": "601",
            "total_variation_0": str(tv * 600)}  # fmt: skip


def fake_runs(rig_factor: dict[str, float], tv_factor: dict[str, float]) -> s2r.Runs:
    rows: dict[str, list[dict[str, str]]] = {"ideal_arm": [], "rig_arm": []}
    for a in s2r.AGENTS:
        for ref in FAMILIES:
            for s in s2r.SEEDS:
                e = 0.01 * (1 + s)
                rows["ideal_arm"].append(row(a, ref, s, e, 1.0))
                rows["rig_arm"].append(row(a, ref, s, e * rig_factor.get(a, 1.0), tv_factor.get(a, 1.0)))
    return s2r.Runs(rows, 0, 0.0, False)


def test_the_comparison_reads_ratios_per_seed_and_the_survival_bounds():
    runs = fake_runs({"gnmpc": 5.0, "snmpc": 1.5, "nmpc": 1.9}, {"nmpc": 4.0})
    _, data = s2r.comparison(runs, "arm")
    assert data["gnmpc"]["ratio_median"] == pytest.approx(5.0) and not data["gnmpc"]["survives"]
    assert data["snmpc"]["ratio_median"] == pytest.approx(1.5) and data["snmpc"]["survives"]
    assert not data["nmpc"]["survives"]  # within 2x error but 4x the input's total variation
    assert data["pid"]["tv_rig"] == pytest.approx(1.0)  # per step: 600 / (601 - 1)
    ideal, rig = s2r.ranking(data)
    assert rig.index("gnmpc") == len(rig) - 1  # worst on the rig


def test_a_failed_rig_episode_counts_and_fails_survival():
    runs = fake_runs({}, {})
    runs.rows["rig_arm"][0] = {**runs.rows["rig_arm"][0], "failed": True}
    _, data = s2r.comparison(runs, "arm")
    agent = runs.rows["rig_arm"][0]["variant"]
    assert data[agent]["failed"] == 1 and not data[agent]["survives"]
    assert math.isinf(data[agent]["rig_mean"])


def test_an_identified_model_is_a_variant_field(tmp_path):
    """``Variant.model_values`` sets fields of the agent's model (the sim-to-real page's identified arm): setting
    the pendulum's m to 1.3 is the same model as the mismatch factor 1.3 (an independent path), bit for bit."""
    import agents
    from nmpc_gym.evaluation.runner import evaluate
    from nmpc_gym.evaluation.spec import EvalConfig, Variant

    pend = ("nmpc_gym/InvertedPendulum-v0",)
    a = Variant("nmpc", model_values=(("m", 1.3),), label="set")
    b = Variant("nmpc", mismatch=1.3, label="scaled")
    rows = evaluate(EvalConfig(pend, ("sine",), (0,), (a, b), 1.0), tmp_path / "run", agents.make)
    by = {json.loads(r["spec"])["label"]: r for r in rows}
    assert by["set"]["rmse_0"] == by["scaled"]["rmse_0"] and by["set"]["effort_0"] == by["scaled"]["effort_0"]
    assert Variant.from_json(a.to_json()) == a and "model_values" not in Variant("nmpc").to_dict()
    with pytest.raises(ValueError, match=r"unknown PendulumParams fields \['J9'\]"):
        evaluate(EvalConfig(pend, ("sine",), (0,), (Variant("nmpc", model_values=(("J9", 1.0),)),), 1.0),
                 tmp_path / "bad", agents.make)  # fmt: skip


def test_the_effect_table_has_a_column_per_agent_it_shows():
    runs = fake_runs({}, {})
    runs.rows["effects_arm"] = []
    lines, table, _ = s2r.effects_table(runs, "arm", s2r.PLANTS["arm"][2])
    header, rule, first = lines[0], lines[1], lines[2]
    assert header.count("|") == rule.count("|") == first.count("|")
    assert set(table["all (the rig)"]) == set(s2r.FEW)


def test_the_ideal_and_rig_rows_are_keyed_by_the_agent():
    """The pinned naive options must not rename the rows: the tables look the ideal and rig rows up by agent name
    (a variant with options and no label is named after its options, and every table came out empty)."""
    from nmpc_gym.evaluation.run_directory import job_row

    configs = s2r.parts(smoke=True)
    for part in ("ideal_arm", "rig_arm", "ideal_pendulum", "rig_pendulum"):
        rows = [job_row((configs[part].envs[0], "sine", 0, v)) for v in configs[part].variants]
        assert {k[0] for k in s2r.by_key(rows)} == set(s2r.AGENTS), part
    for v in configs["rig_arm"].variants:
        assert dict(v.options) == dict(s2r.naive(v.agent)), v  # the naive agent: no estimator, no PID filter
