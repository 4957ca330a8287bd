"""The extension point is real: a plant defined in one file outside the package (tests/example_plant.py)
gets an env id, passes the checkers and runs every MPC agent, PID and the evaluation harness."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agents
import nmpc_gym
from example_plant import SPRING, SpringParams
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.runner import evaluate

ENV_ID = "example/CubicSpring-v0"
SPRING_U_MAX = SpringParams().u_limit
if ENV_ID not in gym.registry:
    nmpc_gym.register_plant_env(ENV_ID, SPRING)


def nrmse(name, reference, seed=0, **options):
    env = gym.make(ENV_ID, reference=reference)
    agent = agents.make(name, env, **options)
    obs, _ = env.reset(seed=seed)
    agent.reset(seed=seed)
    ys, rs, done = [], [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        done = terminated or truncated
        ys.append(info["output"])
        rs.append(info["reference"])
    y, r = np.array(ys)[50:], np.array(rs)[50:]
    return float(np.sqrt(np.mean((y - r) ** 2)) / r.std())


def test_registered_env_passes_the_checker_and_knows_its_plant():
    env = gym.make(ENV_ID, reference="sine_fixed", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(symmetric and normalized|dtype float64).*")
        check_env(env.unwrapped)
    task = env.unwrapped.task
    assert task.plant is SPRING and isinstance(task.params, SpringParams) and task.u_max.tolist() == [20.0]
    with pytest.raises(ValueError, match="already registered"):
        nmpc_gym.register_plant_env(ENV_ID, SPRING)


# Measured (seed 0): sine PID 0.695, nMPC 0.0019, SnMPC 0.0138, PIDnMPC 0.0464;
# irregular PID 0.606, nMPC 0.031, SnMPC 0.063, PIDnMPC 0.079. Thresholds: measured x 1.25.
@pytest.mark.parametrize(
    "reference,expected",
    [
        ("sine_fixed", {"pid": 0.695, "nmpc": 0.0019, "snmpc": 0.0138, "pidnmpc": 0.0464}),
        ("irregular_fixed", {"pid": 0.606, "nmpc": 0.031, "snmpc": 0.063, "pidnmpc": 0.079}),
    ],
)
def test_every_mpc_agent_tracks_the_new_plant_far_better_than_pid(reference, expected):
    got = {name: nrmse(name, reference) for name in expected}
    for name, value in expected.items():
        assert got[name] <= 1.25 * value, (name, got)
    assert got["pid"] >= 0.8 * expected["pid"], got  # the baseline is what we think it is
    assert max(got["nmpc"], got["snmpc"], got["pidnmpc"]) < 0.15 * got["pid"], got


def test_the_harness_runs_the_new_plant_with_mismatch(tmp_path):
    config = EvalConfig(
        envs=(ENV_ID,),
        references=("sine_fixed",),
        seeds=(0, 1),
        variants=(Variant("pid"), Variant("nmpc"), Variant("nmpc", mismatch=1.3)),
        duration=2.0,
    )
    rows = evaluate(config, tmp_path / "run", agents.make, workers=2)
    assert len(rows) == 6 and not any(r["failed"] for r in rows)
    score = {(r["variant"], r["seed"]): float(r["nrmse_worst"]) for r in rows}
    for seed in ("0", "1"):
        assert score[("nmpc", seed)] < 0.1 * score[("pid", seed)]
        assert score[("nmpc model x1.3", seed)] != score[("nmpc", seed)]  # the k3 mismatch reached the model


def test_linear_dmc_and_gnmpc_run_on_the_new_plant_too():
    # measured (seed 0, sine): linear DMC 0.1216 (its step-response model is linear; the cubic spring at
    # 0.5 m is not), gnmpc 1.01e-6, PID 0.695; thresholds measured x 1.1 (gnmpc x 1.5)
    dmc, gn, pid = nrmse("dmc", "sine_fixed"), nrmse("gnmpc", "sine_fixed"), nrmse("pid", "sine_fixed")
    assert dmc <= 1.1 * 0.1216 and gn <= 1.5 * 1.01e-6 and dmc < 0.25 * pid, (dmc, gn, pid)


def test_rl_trains_saves_loads_and_acts_on_the_new_plant(tmp_path):
    """agents.rl.training.train works on an own plant's registered id, with the features scaled by its Plant
    record; the saved model loads through agents.make (and pickles, for process pools) and acts finitely.
    A tiny budget (2048 steps, 4 envs): no tracking quality is claimed, only the round trip."""
    import pickle

    from dataclasses import replace

    from agents.rl.config import SHIPPED
    from agents.rl.policy import read_metadata
    from agents.rl.training import train

    ppo = SHIPPED["ppo"]
    hp = {**ppo.hyperparameters, "n_steps": 256, "batch_size": 256, "n_epochs": 2}
    meta = train(ENV_ID, replace(ppo, steps=2048, n_envs=4, eval_freq=2048, hyperparameters=hp), out=tmp_path)
    assert meta["env_id"] == ENV_ID and meta["steps"] == 2048 and np.isfinite(meta["chosen_score"])
    saved = read_metadata(meta["model_path"])  # what the loader reads: the features come from the Plant record
    assert saved["features"]["state_scale"] == list(SPRING.rl_state_scale)
    assert saved["features"]["error_scale"] == SPRING.rl_error_scale
    assert saved["env_id"] == ENV_ID and saved["dt"] == gym.make(ENV_ID).unwrapped.dt
    env = gym.make(ENV_ID, reference="sine_fixed", duration=2.0)
    agent = agents.make("ppo", env, model_path=meta["model_path"])
    clone = pickle.loads(pickle.dumps(agent))
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    clone.reset(seed=0)
    us, done = [], False
    while not done:
        u = agent.act(obs)
        assert agent.last_info["fallback"] is None and np.array_equal(u, clone.act(obs))
        us.append(u)
        obs, _, terminated, truncated, _ = env.step(u)
        done = terminated or truncated
    us = np.array(us)
    assert len(us) == 200 and np.all(np.isfinite(us)) and np.all(np.abs(us) <= SPRING_U_MAX)
    assert np.ptp(us) > 0  # the policy reacts to its observations
    with pytest.raises(ValueError, match=r"ships models for .* only; train one in the process that registers"):
        agents.make("ppo", env)  # no packaged model for an own plant: the message says how to get one


def test_rl_training_refuses_an_env_that_is_not_a_tracking_env():
    from agents.rl.training import train

    with pytest.raises(ValueError, match="'CartPole-v1' is not a nmpc_gym tracking env.*register_plant_env"):
        train("CartPole-v1")
    with pytest.raises(ValueError, match="unknown env 'example/NoSuchPlant-v0'.*register_plant_env"):
        train("example/NoSuchPlant-v0")
    with pytest.raises(ValueError, match="expected an nmpc_gym env"):
        agents.make("ppo", gym.make("CartPole-v1"))


def _own_plant_command(tmp_path):
    """A module that registers the example plant, and the environment that finds it (a separate process, so
    nothing registered by this test module helps)."""
    import os

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "my_plant.py").write_text(
        f"import nmpc_gym\nfrom example_plant import SPRING\n\nnmpc_gym.register_plant_env({ENV_ID!r}, SPRING)\n"
    )
    return root, {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(root / "tests")])}


def test_evaluate_takes_an_own_plant_with_import(tmp_path):
    """``--import MODULE`` registers an own plant before the command reads its env id. Negative control:
    without it, the command refuses the id as unknown; a module that does not exist is named."""
    root, env = _own_plant_command(tmp_path)
    evaluate = [sys.executable, str(root / "scripts" / "evaluate.py"), "--envs", ENV_ID, "--agents", "pid",
                "--references", "step", "--seeds", "0", "--duration", "0.5", "--workers", "1", "--no-figures",
                "--out", str(tmp_path / "run")]  # fmt: skip
    out = subprocess.run([*evaluate, "--import", "my_plant"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "1 episodes in" in out.stdout
    refused = subprocess.run(evaluate, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert refused.returncode != 0 and f"unknown env {ENV_ID!r}" in refused.stderr
    missing = subprocess.run([*evaluate, "--import", "no_such_module_xyz"], capture_output=True, text=True, env=env)
    assert missing.returncode == 2 and "--import no_such_module_xyz" in missing.stderr


@pytest.mark.slow
def test_train_rl_takes_an_own_plant_with_import(tmp_path):
    """``scripts/train_rl.py --import MODULE --env <own id>`` trains and writes a model (tiny budget)."""
    root, env = _own_plant_command(tmp_path)
    train = [sys.executable, str(root / "scripts" / "train_rl.py"), "--import", "my_plant", "--env", ENV_ID,
             "--steps", "1024", "--n-envs", "4", "--eval-freq", "1024", "--out", str(tmp_path / "models"),
             "--no-progress"]  # fmt: skip
    out = subprocess.run(train, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert list((tmp_path / "models").glob("ppo_CubicSpring-v0*.zip")), sorted(os.listdir(tmp_path / "models"))
