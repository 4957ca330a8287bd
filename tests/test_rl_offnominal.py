"""The off-nominal levers of the RL agents: the env's disturbance randomisation (``disturbance_range``), the error and
input history of the features, their training config fields and the off-nominal page's bookkeeping; each against
an independent path (the env's fixed ``input_disturbance``, a hand-kept history, the batch against the single env)
with a negative control."""

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from dataclasses import replace

from agents.rl.config import DR_LEVERS, SHIPPED, TrainConfig
from agents.rl.features import Features

PEND, VDP, ARM = nmpc_gym.ENV_IDS
RIG = "nmpc_gym/InvertedPendulumRig-v0"


def _kw(env_id, **kw):
    return {**kw, **({"dynamics": "compiled"} if env_id == ARM else {})}


@pytest.mark.parametrize("env_id", [PEND, VDP, ARM, RIG])
def test_disturbance_range_batch_equals_single_env_through_autoresets(env_id):
    kw = _kw(env_id, disturbance_range=0.2, duration=0.3)
    n = 3
    batch = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(env_id, **kw) for _ in range(n)]
    obs, info = batch.reset(seed=11)
    starts = [e.reset(seed=11 + i) for i, e in enumerate(singles)]
    assert np.array_equal(obs, np.stack([o for o, _ in starts]))
    assert np.array_equal(info["input_disturbance"], np.stack([i["input_disturbance"] for _, i in starts]))
    rng = np.random.default_rng(0)
    high = batch.single_action_space.high
    resets = 0
    for _ in range(70):  # two episode ends per env (next-step autoreset: the single envs reset on done)
        u = rng.uniform(-1, 1, (n, len(high))) * high
        ob, r, te, tr, inf = batch.step(u)
        for i, e in enumerate(singles):
            if getattr(e, "_done_once", False):
                o, info_i = e.reset()
                e._done_once = False
                assert np.array_equal(ob[i], o) and np.array_equal(
                    inf["input_disturbance"][i], info_i["input_disturbance"]
                )
                resets += 1
                continue
            o, ri, tei, tri, _ = e.step(u[i])
            assert np.array_equal(ob[i], o) and r[i] == ri
            e._done_once = tei or tri
    assert resets >= 2 * n


@pytest.mark.parametrize("env_id", [PEND, ARM])
def test_a_drawn_disturbance_acts_as_the_fixed_one(env_id):
    """The episode with a drawn disturbance is the episode of the env whose fixed input_disturbance is that draw
    (the fixed disturbance's own code path); without the disturbance the states differ (negative control)."""
    drawn = gym.make(env_id, **_kw(env_id, disturbance_range=0.1))
    _, info = drawn.reset(seed=5)
    d = info["input_disturbance"]
    u_max = drawn.unwrapped.task.u_max
    assert np.all(np.abs(d) <= 0.1 * u_max) and np.all(d != 0)
    fixed = gym.make(env_id, **_kw(env_id, input_disturbance=d))
    plain = gym.make(env_id, **_kw(env_id))
    o1, o2, o3 = drawn.reset(seed=5)[0], fixed.reset(seed=5)[0], plain.reset(seed=5)[0]
    assert np.array_equal(o1, o2) and np.array_equal(o1, o3)  # the draw comes after x0 and the reference
    u = np.zeros(len(u_max))
    for _ in range(50):
        o1, o2, o3 = drawn.step(u)[0], fixed.step(u)[0], plain.step(u)[0]
    assert np.array_equal(o1, o2)
    assert not np.allclose(o1, o3)


def test_the_draws_cover_the_range_and_bad_ranges_are_refused():
    env = gym.make(ARM, dynamics="compiled", disturbance_range=0.25)
    u_max = env.unwrapped.task.u_max
    draws = np.array([env.reset(seed=s)[1]["input_disturbance"] for s in range(400)]) / u_max
    assert np.all(np.abs(draws) <= 0.25) and np.all(draws.max(axis=0) > 0.24) and np.all(draws.min(axis=0) < -0.24)
    assert abs(draws.mean()) < 0.02  # uniform, centred
    assert "input_disturbance" not in gym.make(ARM).reset(seed=0)[1]  # no draw without a range
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="disturbance_range"):
            gym.make(PEND, disturbance_range=bad)


def test_history_features_hold_the_past_errors_and_actions():
    task = gym.make(PEND).unwrapped.task
    f = Features.for_task(task, history=2)
    base = Features.for_task(task)
    assert f.dim(task) == base.dim(task) + 2 * (task.ny + task.nu)  # negative control: history 0 has none
    tracker, plain = f.tracker(task), base.tracker(task)
    x = np.zeros(task.nx)
    errors, actions = [0.1, -0.2, 0.3, 0.05], [0.5, -0.4, 0.2, 0.9]
    for k, (e, a) in enumerate(zip(errors, actions, strict=True)):
        R = np.full((task.preview + 1, task.ny), e)
        out, ref = tracker.features(x, R), plain.features(x, R)
        assert np.array_equal(out[: len(ref)], ref)  # the other features unchanged
        past_e = [errors[k - j] / f.error_scale if k - j >= 0 else 0.0 for j in (1, 2)]
        past_a = [actions[k - j] if k - j >= 0 else 0.0 for j in (2, 3)]
        np.testing.assert_allclose(out[len(ref) :], np.array(past_e + past_a, np.float32))
        tracker.action(np.array([a]))
        plain.action(np.array([a]))
    tracker.reset()
    assert not np.any(tracker.features(x, R)[len(ref) :])
    with pytest.raises(ValueError, match="history"):
        Features.for_task(task, history=-1)


def test_the_config_fields_reach_the_training_envs():
    c = replace(SHIPPED["ppo"], n_envs=2, disturbance=0.15, history=3)
    assert TrainConfig.from_json(c.to_json()) == c
    assert TrainConfig.from_json({k: v for k, v in c.to_json().items() if k not in ("disturbance", "history")}) == (
        replace(c, disturbance=None, history=0)
    )  # the configs stored before the fields existed
    from agents.rl.training import build

    training = build(PEND, c)
    venv = training.venv.venv  # VecMonitor -> RLVecEnv
    assert venv.venv.single_env.disturbance_range == 0.15 and training.features.history == 3
    assert training.venv.observation_space.shape == (Features.for_task(venv.task, history=3).dim(venv.task),)
    for bad, match in (
        ({"disturbance": 1.5}, "disturbance"),
        ({"disturbance": -0.1}, "disturbance"),
        ({"history": -2}, "history"),
    ):
        with pytest.raises(ValueError, match=match):
            replace(SHIPPED["ppo"], **bad)


def test_the_levers_and_conditions_of_the_offnominal_page():
    from experiments.rl import offnominal as o

    from agents.rl.training import randomize_plant

    r = randomize_plant(ARM, 0.4, 0.1)
    assert r["m2"] == (0.6, 1.4) and r["m1"] == (0.9, 1.1)
    assert not {"g", "u_limit1", "u_limit2", "J1", "J2", "coulomb_eps"} & set(r)  # limits, constants, zeros
    assert o.lever_config(PEND, "none", 0) == o.BASE == SHIPPED["ppo"]
    assert o.lever_config(PEND, "disturbance + history", 0) == replace(SHIPPED["ppo"], **DR_LEVERS)  # ppo_dr
    assert o.lever_config(PEND, "disturbance", 1) == replace(o.BASE, disturbance=o.TRAIN_DISTURBANCE, seed=1)
    with pytest.raises(ValueError, match="unknown lever"):
        o.lever_config(PEND, "magic", 0)
    assert not o.model_variants(o.Path("/nonexistent"), PEND, (0,))[1:]  # nMPC alone: no model trained there
    from nmpc_gym.evaluation.spec import Variant

    variants = (Variant("nmpc", label="nmpc"), Variant("ppo", label="none | 0"))
    dist = o.condition_config(PEND, "disturbance", variants, (100,))
    assert {v.input_disturbance for v in dist.variants} == {0.1 * 20.0} and dist.references == ("sine", "irregular")
    plant = o.condition_config(PEND, "plant x1.3", variants, (100,))
    assert {v.plant_factors for v in plant.variants} == {((None, 1.3),)}
    beyond = o.condition_config(PEND, "beyond the limits", variants, (100,))
    assert beyond.seeds == (0,) and all(ref.startswith("experiments.yardstick:pendulum") for ref in beyond.references)


def test_the_base_row_adopts_the_shipped_models_only_if_they_are_its_config(tmp_path):
    from agents.rl import default_model_path, read_metadata
    from experiments.rl import offnominal as o

    is_base = TrainConfig.from_metadata(read_metadata(default_model_path("ppo", PEND))) == o.BASE
    copied = o.adopt_shipped(tmp_path, (PEND,), (0,))
    assert copied == ([o.model_path(tmp_path, PEND, "none", 0)] if is_base else [])
    assert [v.label for v in o.model_variants(tmp_path, PEND, (0,))] == ["nmpc"] + (["none | 0"] if is_base else [])


def test_the_summary_checks_mean_and_median_against_the_limits():
    from experiments.rl import offnominal as o

    data = {
        PEND: {
            c: {"sine": {"nmpc": [1.0, 1.0, 10.0], "none | 0": [1.4, 1.4, 30.0], "disturbance | 0": [1.0, 1.0, 1.0]}}
            for c, *_ in o.CONDITIONS
        }
    }
    s = o.summarise(data)[PEND]
    # the base row: mean 32.8 / 12 = 2.7x (fails every limit), median 1.4 / 1.0 (holds them)
    assert s["none"]["disturbance"]["ratio_mean"] == pytest.approx(32.8 / 12)
    assert s["none"]["disturbance"]["ratio_median"] == pytest.approx(1.4)
    assert not s["none"]["disturbance"]["holds"] and s["disturbance"]["disturbance"]["holds"]
    assert o.chosen({PEND: s}) == "disturbance"


def test_the_command_line_sets_the_levers():
    from experiments.cli import train_config, train_parser

    env_id, config = train_config(train_parser().parse_args(["--env", PEND, "--disturbance", "0.15", "--history", "4"]))
    assert env_id == PEND and config == replace(SHIPPED["ppo"], disturbance=0.15, history=4)
    assert train_config(train_parser().parse_args(["--env", PEND]))[1] == SHIPPED["ppo"]  # neither by default


def test_the_budget_curve_configs_and_page(tmp_path):
    from experiments.rl import budget as b

    c = b.budget_config(ARM, "disturbance", 0.5, 2)
    assert c.steps == 500_000 and c.seed == 2 and c.disturbance is not None and c.eval_freq == SHIPPED["ppo"].eval_freq
    with pytest.raises(ValueError, match="budget"):
        b.budget_config(ARM, "disturbance", 0.0, 0)
    assert b.model_path(tmp_path, ARM, "disturbance + plant", 0.5, 1).name == "TwoLinkArm-v0_0.5M_seed1.zip"
    points = [
        {"budget_M": m, "seed": s, "steps": m * 1e6, "train_wall_s": 60.0 * m, "nominal": 2.0 / m, "disturbance": 3.0}
        for m in (0.5, 1.0)
        for s in (0, 1)
    ]
    data = {"env_id": ARM, "lever": "disturbance", "budgets": [0.5, 1.0, 2.0], "seeds": [0, 1], "points": points}
    b.figure(data, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    page = b.markdown(data, "cmd", "prov")
    assert "| 0.5 | 2 | 4.00; 4.00 | 3.00; 3.00 | 0.5 |" in page and "Not trained yet: 2M" in page


def test_randomize_plant_others_and_its_bad_values():
    from agents.rl.training import randomize_plant

    assert randomize_plant(PEND, 0.4, 0.1) == {"m": (0.6, 1.4), "l": (0.9, 1.1), "b": (0.9, 1.1)}
    assert randomize_plant(PEND, 0.4) == {"m": (0.6, 1.4)}  # negative control: others 0, the mismatch field alone
    assert list(randomize_plant(VDP, 0.4, 0.1)) == ["mu", "k"]  # in field order (the order of the draws)
    for args, match in (((0.0,), "fraction"), ((0.3, 1.0), "others"), ((0.3, -0.1), "others"), ((1.2,), "fraction")):
        with pytest.raises(ValueError, match=match):
            randomize_plant(PEND, *args)


def test_ship_adopts_a_model_only_with_exactly_a_shipped_config(tmp_path):
    import json

    from experiments.rl.ship import adopt, shipped_models

    src, runs = tmp_path / "elsewhere", tmp_path / "runs"
    src.mkdir()
    runs.mkdir()
    for name, config in (("a", replace(SHIPPED["ppo"], seed=1)), ("b", replace(SHIPPED["ppo"], seed=1, history=4))):
        (src / f"{name}.json").write_text(
            json.dumps({"algo": "ppo", "env_id": PEND, "name": name, "config": config.to_json()})
        )
        (src / f"{name}.zip").write_bytes(name.encode())
    models = shipped_models((PEND,), None, runs)
    assert adopt([src], models, runs) == ["ppo_InvertedPendulum-v0_seed1"]  # b (history 4) is no shipped model
    assert (runs / "ppo_InvertedPendulum-v0_seed1.zip").read_bytes() == b"a"
    assert (
        json.loads((runs / "ppo_InvertedPendulum-v0_seed1.json").read_text())["name"] == "ppo_InvertedPendulum-v0_seed1"
    )
    assert adopt([src], models, runs) == []  # adopted once: the next run keeps it


def test_the_results_pages_offnominal_targets_compare_with_nmpc_under_the_same_condition():
    """experiments.results.rl_targets on hand-made rows: ppo at 1.2x nMPC nominally, 1.9x / 2.5x under the
    disturbance (sine / irregular), 3x on the plant x0.7 and 1x on x1.3, 1.4x beyond the limits."""
    from experiments.results import rl_targets
    from nmpc_gym.evaluation.spec import Variant

    def row(ref, agent, value, spec=None, **extra):
        spec = spec or Variant(agent)  # the row's agent is the variant's name, as a sweep writes it
        return {"env": PEND, "reference": ref, "variant": spec.name, "spec": spec.to_json(), "failed": False,
                "diverged": "False", "nrmse_worst": str(value), "rmse_worst": str(value),
                "steady_offset_pct_y0": "0.5", **extra}  # fmt: skip

    main, checks = [], []
    for _ in range(3):  # three episodes each
        for ref in ("step", "sine", "irregular", "random"):
            main += [
                row(ref, "nmpc", 0.01),
                row(ref, "ppo", 0.012),
                row(ref, "pid", 0.05),
                row(ref, "ppo_residual", 0.04),
            ]
            for f, ratio in ((0.7, 3.0), (1.3, 1.0)):
                for agent, value in (("nmpc", 0.01), ("ppo", 0.01 * ratio)):
                    main.append(row(ref, agent, value, Variant(agent, plant_factors=((None, f),))))
        for ref, ratio in (("sine", 1.9), ("irregular", 2.5)):
            checks += [dict(row(ref, a, v), check="disturbance") for a, v in (("nmpc", 0.02), ("ppo", 0.02 * ratio))]
        checks += [dict(row("experiments.yardstick:pendulum_sine_1_3", a, v), check="beyond") for a, v in
                   (("nmpc", 0.2), ("ppo", 0.28), ("pid", 0.5), ("ppo_residual", 0.4))]  # fmt: skip
    lines = [line for line in rl_targets(main, checks) if line.startswith(f"| {PEND.split('/')[-1]} | ppo |")]

    def held(target):
        (line,) = [line for line in lines if f"| {target}" in line]
        return line.rsplit("|", 2)[1].strip()

    assert held("sine: nRMSE <= 1.5x nMPC's") == "yes, yes"
    assert held("sine+dist: nRMSE <= 2x nMPC's") == "yes, yes"
    assert held("irregular+dist: nRMSE <= 2x nMPC's") == "**no**, **no**"
    assert held("sine+plant x0.7: nRMSE <= 2x nMPC's") == "**no**, **no**"
    assert held("sine+plant x1.3: nRMSE <= 2x nMPC's") == "yes, yes"
    assert held("beyond the limits: nRMSE <= 1.5x nMPC's") == "yes, yes"


def test_ship_trains_again_a_model_of_an_earlier_config_under_the_same_stem(tmp_path):
    import json

    from experiments.rl.ship import shipped_models, trained

    models = dict(shipped_models((PEND,), None, tmp_path))
    kw = models["ppo_dr_InvertedPendulum-v0"]
    path = tmp_path / "ppo_dr_InvertedPendulum-v0.json"
    assert not trained(path, kw)  # nothing there
    path.write_text(json.dumps({"algo": "ppo", "env_id": PEND, "config": kw["config"].to_json()}))
    assert trained(path, kw)
    earlier = replace(SHIPPED["ppo"], randomize={"m": (0.7, 1.3)})  # the ppo_dr of before DR_LEVERS
    path.write_text(json.dumps({"algo": "ppo", "env_id": PEND, "config": earlier.to_json()}))
    assert not trained(path, kw)
