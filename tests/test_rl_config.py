"""One training config (agents.rl.config): the command line's documented commands, experiments.rl.ship and
train() build the same TrainConfig and, on a tiny budget, bit-identical weights; a model's metadata gives its
config back, also for the metadata the shipped models were written with before the config existed."""

import hashlib
import json
import shlex
from dataclasses import replace
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

import nmpc_gym  # noqa: E402
from agents.rl import MODEL_DIR, SHIPPED, Residual, TrainConfig, legacy_config, read_metadata  # noqa: E402
from agents.rl.config import HYPERPARAMS  # noqa: E402
from agents.rl.training import randomize_plant, retrain, train  # noqa: E402
from experiments.cli import train_config, train_parser  # noqa: E402
from experiments.rl.ship import shipped_models  # noqa: E402

PEND, VDP, ARM = nmpc_gym.ENV_IDS
ROOT = Path(__file__).resolve().parents[1]


def documented(path: str, comment: str) -> list[str]:
    """The train_rl.py arguments of the command a doc page marks with ``comment``."""
    for line in (ROOT / path).read_text().splitlines():
        if "scripts/train_rl.py" in line and comment in line:
            return shlex.split(line.split("#")[0])[2:]
    raise AssertionError(f"no train_rl.py command marked {comment!r} in {path}")


def cli_config(argv: list[str]) -> tuple[str, TrainConfig]:
    return train_config(train_parser().parse_args(argv))


def ship_configs(steps: int | None = None) -> dict[str, tuple[str, TrainConfig]]:
    """ship.py's (env, config) per model stem, the v0 Van der Pol (still shipped) included."""
    envs = (*nmpc_gym.ENV_IDS, "nmpc_gym/VanDerPol-v0")
    return {stem: (kw["env_id"], kw["config"]) for stem, kw in shipped_models(envs, steps, Path("runs"))}


def test_one_shipped_config_per_algorithm_round_trips_through_json():
    assert set(SHIPPED) == {"ppo", "sac", "td3"} and all(c.algo == a for a, c in SHIPPED.items())
    ppo = SHIPPED["ppo"]
    assert (ppo.steps, ppo.n_envs, ppo.eval_freq, ppo.reward, ppo.tolerance) == (
        2_000_000,
        128,
        250_000,
        "rate",
        (1, 0.05),
    )
    assert ppo.hyperparameters == HYPERPARAMS["ppo"] and ppo.hyperparameters is not HYPERPARAMS["ppo"]
    dr = replace(ppo, randomize=randomize_plant(ARM), residual=Residual(scale=0.2), preview_steps=[0, 4])
    for config in (*SHIPPED.values(), dr):
        data = json.loads(json.dumps(config.to_json()))
        assert TrainConfig.from_json(data) == config
    assert dr.preview_steps == (0, 4) and dr.randomize == {"m2": (0.7, 1.3)}
    with pytest.raises(ValueError, match=r"unknown TrainConfig field\(s\) \['algorithm'\]"):
        TrainConfig.from_json({**ppo.to_json(), "algorithm": "ppo"})


def test_the_documented_commands_are_the_shipped_trainings():
    """docs/rl.md's and the README's commands give exactly ship.py's configs (the shipped n_envs, budget and
    validation frequency included); the command line's other algorithms start from their shipped value."""
    ship = ship_configs()
    env, config = cli_config(documented("docs/rl.md", "the shipped PPO configuration"))
    assert (env, config) == ship["ppo_TwoLinkArm-v0"] and config == SHIPPED["ppo"]
    assert cli_config(documented("README.md", "the shipped PPO configuration")) == ship["ppo_TwoLinkArm-v0"]
    assert cli_config(documented("docs/rl.md", "ppo_residual")) == ship["ppo_residual_TwoLinkArm-v0"]
    assert cli_config(documented("docs/rl.md", "ppo_dr")) == ship["ppo_dr_TwoLinkArm-v0"]
    assert cli_config(["--env", VDP, "--algo", "sac"]) == (VDP, SHIPPED["sac"])
    env, changed = cli_config(["--env", PEND, "--n-envs", "8", "--no-tolerance", "--learning-rate", "1e-3"])
    hp = {**SHIPPED["ppo"].hyperparameters, "learning_rate": 1e-3}
    assert changed == replace(SHIPPED["ppo"], n_envs=8, tolerance=None, hyperparameters=hp)


def test_command_line_refuses_contradictions(tmp_path, capsys):
    from experiments.cli import train_main

    for argv, match in (
        (["--env", PEND, "--vec-env", "dummy"], "runs on the native batch"),
        (["--env", PEND, "--tolerance", "1", "0.1", "--no-tolerance"], "not both"),
        (["--env", PEND, "--residual-scale", "0.2"], "--residual-scale needs --residual"),
        (["--algo", "ppo"], "--env is required"),
        (["--from-model", str(MODEL_DIR / "ppo_VanDerPol-v1.zip"), "--algo", "sac"], "contradicts"),
    ):
        assert train_main([*argv, "--out", str(tmp_path)]) == 2
        assert match in capsys.readouterr().err


def test_every_shipped_model_maps_to_the_config_it_was_trained_with():
    """A model's metadata gives its config: the stored "config", or for metadata that predates it (all but the
    ppo_dr models of the current envs) the mapping legacy_config. For the PPO models that is exactly the config
    ship.py trains them with (so ``retrain`` / ``--from-model`` repeat the shipped training), for the SAC models
    the shipped SAC on one DummyVecEnv env with their recorded reward and hyperparameters."""
    ship = ship_configs()
    paths = sorted(MODEL_DIR.glob("*.json")) + sorted((MODEL_DIR / "seeds").glob("*.json"))
    rig = [p for p in paths if "Rig-v0" in p.name]  # trained with TrainConfig: the test below
    paths = [p for p in paths if p not in rig]
    assert len(paths) == 4 * 5 + 3
    legacy = 0
    for path in paths:
        meta = json.loads(path.read_text())
        config = TrainConfig.from_metadata(meta)
        if "config" not in meta:
            legacy += 1
            assert config == legacy_config(meta)
        if meta["algo"] == "ppo":
            assert (meta["env_id"], config) == ship[meta["name"]], path.name
        else:
            expected = replace(
                SHIPPED["sac"],
                hyperparameters=meta["hyperparameters"],
                reward=meta.get("train_reward", "env"),
                vec_env="dummy",
            )
            assert config == expected, path.name
            assert config.eval_freq == 10_000
    assert legacy == 4 * 4 + 1 + 3  # ppo (3 seeds) and ppo_residual per env, v0's ppo_dr, the SAC models
    env, config = cli_config(["--from-model", str(MODEL_DIR / "ppo_residual_VanDerPol-v1.zip")])
    assert (env, config) == ship["ppo_residual_VanDerPol-v1"]


def test_legacy_eval_freq_is_the_roundest_that_reproduces_the_validation_steps():
    from agents.rl.config import _eval_freq, _validated_at

    ppo = read_metadata(MODEL_DIR / "ppo_TwoLinkArm-v0.zip")
    assert _eval_freq(ppo["validation_timesteps"], 128, ppo["steps"]) == 250_000
    assert _validated_at(250_000, 128, ppo["steps"]) == ppo["validation_timesteps"]
    assert _validated_at(10_000, 128, ppo["steps"]) != ppo["validation_timesteps"]  # the frequency matters
    with pytest.raises(ValueError, match="no eval_freq reproduces"):
        _eval_freq([250_112, 400_000, 2_015_232], 128, 2_015_232)


def weights(path: str) -> str:
    from stable_baselines3 import PPO

    h = hashlib.sha256()
    for key, value in sorted(PPO.load(path, device="cpu").policy.state_dict().items()):
        h.update(key.encode() + value.numpy().tobytes())
    return h.hexdigest()


@pytest.mark.slow
def test_command_line_ship_train_and_retrain_give_bit_identical_weights(tmp_path):
    """The shipped PPO on a tiny budget (one rollout of the shipped 128 envs x 128 steps): the documented
    command, ship.py, train() and a retrain from the written metadata give the same weights."""
    from experiments.cli import train_main
    from experiments.rl import ship

    steps = 128 * 128
    argv = [*documented("docs/rl.md", "the shipped PPO configuration"), "--steps", str(steps), "--no-progress"]
    argv[argv.index("--env") + 1] = PEND
    assert train_main([*argv, "--out", str(tmp_path / "cli")]) == 0
    stem, kw = next(
        (s, k) for s, k in shipped_models((PEND,), steps, tmp_path / "ship") if s == "ppo_InvertedPendulum-v0"
    )
    (tmp_path / "ship").mkdir()
    shipped = ship._train(kw)
    assert not isinstance(shipped, str), shipped
    direct = train(PEND, replace(SHIPPED["ppo"], steps=steps), out=tmp_path / "train")
    again = retrain(Path(direct["model_path"]), out=tmp_path / "retrain")
    cli = read_metadata(tmp_path / "cli" / f"{stem}.zip")
    assert cli["config"] == shipped["config"] == direct["config"] == again["config"]
    assert cli["n_envs"] == 128 and cli["config"]["eval_freq"] == 250_000
    digests = {weights(str(tmp_path / d / f"{stem}.zip")) for d in ("cli", "ship", "train", "retrain")}
    assert len(digests) == 1
    # negative control: another seed gives other weights (the digest sees the training)
    other = train(PEND, replace(SHIPPED["ppo"], steps=steps, seed=1), out=tmp_path / "seed1")
    assert weights(other["model_path"]) not in digests


def test_no_make_target_writes_the_shipped_models_but_rl_models():
    """make train-rl trains into runs/; only make rl-models (experiments.rl.ship) writes agents/models."""
    targets, current = {}, None
    for line in (ROOT / "Makefile").read_text().splitlines():
        if (
            line
            and not line[0].isspace()
            and ":" in line
            and not line.startswith("#")
            and "=" not in line.split(":")[0]
        ):
            current = line.split(":")[0]
        elif line.startswith("\t") and current:
            targets.setdefault(current, []).append(line)
    writers = [
        t for t, recipe in targets.items() if any("agents/models" in r or "experiments.rl.ship" in r for r in recipe)
    ]
    assert writers == ["rl-models"]
    assert any("--out runs/" in r for r in targets["train-rl"])


def test_the_rig_models_are_the_shipped_ppo_config_on_the_rig_ids():
    """The PPO models trained on the rig ids (domain randomisation over the rig's effects) store their TrainConfig:
    the shipped PPO's, unchanged, so ``retrain`` repeats them."""
    paths = sorted(MODEL_DIR.glob("ppo_*Rig-v0.json"))
    assert paths
    for path in paths:
        meta = json.loads(path.read_text())
        assert meta["env_id"] in nmpc_gym.RIG_IDS
        assert TrainConfig.from_metadata(meta) == SHIPPED["ppo"], path.name
