"""RL reporting across training seeds (experiments.rl.report) against independent computations, and the shipped
model set (experiments.rl.ship)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import trim_mean

import nmpc_gym
from agents.rl.config import DR_LEVERS, SHIPPED
from experiments.rl.report import curve_bands, seed_statistics
from experiments.rl.ship import SEEDS, shipped_models


def test_seed_statistics_iqm_is_scipys_trimmed_mean_and_reproducible():
    rng = np.random.default_rng(0)
    x = rng.lognormal(size=(3, 10))
    st = seed_statistics({"a": x, "b": 2 * x})
    assert st["a"]["iqm"] == pytest.approx(trim_mean(x.ravel(), 0.25), rel=1e-12)
    assert st["a"]["mean"] == pytest.approx(x.mean(), rel=1e-12)
    assert st["a"]["iqm_lo"] < st["a"]["iqm"] < st["a"]["iqm_hi"]
    assert st["a"]["mean_lo"] < st["a"]["mean"] < st["a"]["mean_hi"]
    assert st["a"]["worst_seed_mean"] == pytest.approx(x.mean(axis=1).max())
    assert st["b"]["iqm"] == pytest.approx(2 * st["a"]["iqm"]) and st["a"]["runs"] == 3
    assert seed_statistics({"a": x}) == seed_statistics({"a": x})  # the bootstrap is seeded
    # an outlier seed moves the mean, hardly the IQM: the statistic does what it is for
    y = x.copy()
    y[0, :3] = 100.0
    out = seed_statistics({"y": y})["y"]
    assert out["mean"] > 5 * st["a"]["mean"] and out["iqm"] < 2 * st["a"]["iqm"]


def test_seed_statistics_refuses_non_finite_or_flat_scores():
    with pytest.raises(ValueError, match="finite \\(seeds, episodes\\) array"):
        seed_statistics({"a": np.array([[1.0, np.nan]])})
    with pytest.raises(ValueError, match="shape \\(4,\\)"):
        seed_statistics({"a": np.ones(4)})


def test_curve_bands_median_and_envelope():
    metas = [
        {
            "validation_timesteps": [0, 100, 200],
            "validation_score": [s, s / 2, s / 4],
            "validation_wall_s": [0.0, 10.0 * k, 20.0 * k],
        }
        for k, s in ((1, 1.0), (2, 2.0), (3, 4.0))
    ]
    x, med, lo, hi = curve_bands(metas, "steps")
    assert x[0] == 0 and x[-1] == 200
    assert np.allclose(med[[0, -1]], [2.0, 0.5]) and np.allclose(lo[[0, -1]], [1.0, 0.25])
    assert np.allclose(hi[[0, -1]], [4.0, 1.0])
    xw, *_ = curve_bands(metas, "wall")
    assert xw[-1] == pytest.approx(20.0)  # the grid every seed covers
    with pytest.raises(ValueError, match="validation_wall_s"):
        curve_bands([{"validation_score": [1.0]}], "wall")


def test_shipped_models_are_three_seeds_a_residual_and_a_randomised_one_per_plant():
    models = shipped_models(tuple(nmpc_gym.ENV_IDS), 1000, Path("runs"))
    assert len(models) == 3 * (len(SEEDS) + 2)
    stems = [s for s, _ in models]
    assert "ppo_TwoLinkArm-v0" in stems and "ppo_TwoLinkArm-v0_seed2" in stems
    configs = {stem: kw["config"] for stem, kw in models}
    assert configs["ppo_residual_VanDerPol-v1"].residual.base == "pid"
    dr = configs["ppo_dr_InvertedPendulum-v0"]
    assert dr.randomize is None and (dr.disturbance, dr.history) == (DR_LEVERS["disturbance"], DR_LEVERS["history"])
    legacy = dict(shipped_models(("nmpc_gym/VanDerPol-v0",), 1000, Path("runs")))  # the ppo_dr kept from before
    assert legacy["ppo_dr_VanDerPol-v0"]["config"] == replace(SHIPPED["ppo"], steps=1000, randomize={"mu": (0.7, 1.3)})
    assert configs["ppo_TwoLinkArm-v0_seed2"].seed == 2
    shipped = SHIPPED["ppo"]
    assert all(
        replace(c, steps=shipped.steps, seed=0, residual=None, randomize=None, disturbance=None, history=0) == shipped
        for c in configs.values()
    )
    assert all(c.steps == 1000 for c in configs.values())
    assert shipped_models(tuple(nmpc_gym.ENV_IDS), None, Path("runs"))[0][1]["config"] == shipped  # the full budget


def test_ppo_search_space_reaches_train_and_the_page(tmp_path):
    """A PPO trial's parameters split into SB3 hyperparameters and TrainConfig fields that make a valid config
    (the shipped PPO's, no tolerance), and a recorded study renders as a page (optuna's FixedTrial and an in-file
    study; no training)."""
    import optuna

    from agents.rl.config import HYPERPARAMS
    from experiments.rl.tuning import SEARCH_SPACES, TRAIN_KWARGS, trial_config, trial_hyperparameters, write_page

    params = {k: v[0] for k, v in SEARCH_SPACES["ppo"].items()}
    hp = trial_hyperparameters(optuna.trial.FixedTrial(params), nu=2, algo="ppo")
    train_kw = {k: hp.pop(k) for k in TRAIN_KWARGS}
    assert set(hp) <= set(HYPERPARAMS["ppo"]) and hp["policy_kwargs"]["log_std_init"] == -2.0
    assert train_kw == {"n_envs": 32, "lr_schedule": "constant", "rate_weight": 1.0}
    config = trial_config("ppo", hp, 1000, 0, 500, train_kw)
    assert config.hyperparameters == {**HYPERPARAMS["ppo"], **hp} and config.tolerance is None
    assert (config.n_envs, config.lr_schedule, config.rate_weight, config.reward) == (32, "constant", 1.0, "rate")
    storage = tmp_path / "s.db"
    study = optuna.create_study(study_name="ppo_TwoLinkArm-v0", storage=f"sqlite:///{storage}")
    for score in (0.5, 0.3):
        t = study.ask()
        trial_hyperparameters(t, 2, "ppo")
        t.set_user_attr("train_wall_s", 60.0)
        t.set_user_attr("curve", [[1000, score * 2], [2000, score]])
        study.tell(t, score)
    text = write_page(storage, "ppo", "nmpc_gym/TwoLinkArm-v0", tmp_path / "p.md", "cmd").read_text()
    assert "2 trials, 2 min" in text and "Best: trial 1, score 0.300" in text and "| 1 | 0.300 |" in text


@pytest.mark.slow
def test_tiny_ablation_trains_every_variant_and_resumes(tmp_path, monkeypatch):
    from experiments.rl import ablation

    monkeypatch.setattr(ablation, "EVAL_SEEDS", (0,))
    monkeypatch.setattr(ablation, "VARIANTS", ablation.VARIANTS[:3])
    monkeypatch.setattr(ablation, "BASE", replace(ablation.BASE, n_envs=8))
    env = "nmpc_gym/InvertedPendulum-v0"
    data = ablation.run(env, 1024, (0,), tmp_path)
    assert [r["variant"] for r in data["table"]] == ["search best", "env reward", "incremental"]
    assert all(r["trained_seeds"] == [0] and not r["failures"] for r in data["table"])
    assert all(np.isfinite(list(r["nrmse_mean"].values())).all() for r in data["table"])
    meta = (tmp_path / "incremental" / "ppo_seed0.json").stat().st_mtime
    again = ablation.run(env, 1024, (0,), tmp_path)  # resumes: nothing retrained
    assert (tmp_path / "incremental" / "ppo_seed0.json").stat().st_mtime == meta
    assert again["table"][2]["nrmse_mean"] == data["table"][2]["nrmse_mean"]
    text = ablation.markdown(data, "cmd", "here")
    assert text.count("\n| ") == 4 and "| search best |" in text and "| 1.00 |" in text


def test_the_search_page_is_what_write_page_writes_from_the_recorded_study(tmp_path, monkeypatch):
    """docs/rl_tuning_ppo.md is generated, not edited: write_page on docs/rl_tuning.db with the command the page
    names gives the page exactly (a hand edit of the page fails this)."""
    import re

    pytest.importorskip("optuna")
    from experiments.rl.tuning import write_page

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the page names the study's storage relative to the project
    page = (root / "docs" / "rl_tuning_ppo.md").read_text()
    command = re.search(r"^Generated by `([^`]+)`", page, flags=re.M)[1]
    argv = command.split()
    assert argv[:3] == ["python", "-m", "experiments.rl.tuning"] and argv[4] == "docs/rl_tuning.db"
    out = write_page(Path(argv[4]), argv[8], argv[3], tmp_path / "page.md", command)
    assert out.read_text() == page
