"""The rig-ready study (experiments/rig_ready.py): its rows make the agents the page says, its survival rule reads
the stored episodes as the page states it, and a smoke run writes the page."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import pytest

from experiments import rig_ready as rr
from nmpc_gym import identification
from nmpc_gym.references import FAMILIES

RIG = "nmpc_gym/InvertedPendulumRig-v0"


def test_each_row_makes_the_agent_it_names():
    env = gym.make(RIG, reference="sine")
    result = identification.identify(env, fields=rr.ID_FIELDS["pendulum"], seed=0, duration=10.0)
    true = identification.oracle(env, 0)
    import agents

    naive = agents.make("nmpc", env, **rr.options("nmpc", "naive", result, true))
    assert naive.observer is None and naive.dead_zone is None
    ready = agents.make("nmpc", env, **rr.options("nmpc", "rig-ready", result, true))
    assert ready.observer_tuning.estimator == "kalman" and ready.dead_zone is None
    lab = agents.make("nmpc", env, **rr.options("nmpc", "lab workflow", result, true))
    assert lab.observer_tuning.delay_compensation == pytest.approx(result.delay)
    assert lab.dead_zone == pytest.approx(result.dead_zone) and lab.model.params == result.params
    oracle = agents.make("nmpc", env, **rr.options("nmpc", "true model", result, true))
    assert oracle.model.params == true.params and oracle.observer_tuning.delay_compensation == true.delay
    offset = agents.make("nmpc", env, **rr.options("nmpc", rr.OFFSET_FREE, result, true))
    assert offset.observer_tuning.estimator == "offset_free"
    pid = agents.make("pid", env, **rr.options("pid", "lab workflow", result, true))
    assert pid.dead_zone == pytest.approx(result.dead_zone) and pid.derivative_cutoff == 5.0


def store_with(tmp_path, errors: dict[str, float], tv: dict[str, float], base: float = 0.01) -> rr.Store:
    """A store with the ideal row at error base (1 + seed), TV 1, and each rig row at a factor of it."""
    store = rr.Store(tmp_path)
    for ref in FAMILIES:
        for seed in range(5):
            e = base * (1 + seed)
            for row, f in {"ideal": 1.0, **errors}.items():
                err = math.inf if f == math.inf else e * f
                store.add({"key": f"arm|nmpc|{row}|{ref}|{seed}", "plant": "arm", "agent": "nmpc", "row": row,
                           "reference": ref, "seed": seed, "error": err, "tv": tv.get(row, 1.0)})  # fmt: skip
    return store


def test_the_survival_rule_is_the_pages(tmp_path):
    """Within 2x (median per seed) and 3x TV with no failure survives; 2.5x, 4x TV or one failure does not."""
    errors = {"naive": 2.5, "rig-ready": 1.9, "lab workflow": 1.0, "true model": 1.0}
    store = store_with(tmp_path / "a", errors, {"lab workflow": 3.5})
    table = rr.survival(store, "arm")["nmpc"]
    assert [table[r]["survives"] for r in ("naive", "rig-ready", "lab workflow", "true model")] == [
        False, True, False, True,
    ]  # fmt: skip
    assert table["rig-ready"]["ratio"] == pytest.approx(1.9) and table["lab workflow"]["tv_ratio"] == 3.5
    failing = store_with(tmp_path / "b", {"true model": math.inf}, {})
    assert rr.survival(failing, "arm")["nmpc"]["true model"]["failed"] == 20
    # 3x the ideal error survives below the floor (0.01): the ideal 0.001-0.005, the rig's median 0.009; not above
    assert rr.survival(store_with(tmp_path / "c", {"naive": 3.0}, {}, base=0.001), "arm")["nmpc"]["naive"]["survives"]
    assert not rr.survival(store_with(tmp_path / "d", {"naive": 3.0}, {}), "arm")["nmpc"]["naive"]["survives"]


def test_a_smoke_run_writes_the_page_and_resumes(tmp_path):
    runs = tmp_path / "runs"
    assert rr.main(["--smoke", "--seeds", "1", "--runs", str(runs)]) == 0
    page = (runs / "rig_ready.md").read_text()
    data = json.loads((runs / "rig_ready.json").read_text())
    assert page.startswith("# The lab workflow on the rig") and "## What it found" in page
    assert set(data) == {"pendulum", "arm"} and "dmc" not in data["pendulum"]["agents"]
    assert {"naive", "rig-ready", "lab workflow", "true model"} <= set(data["arm"]["agents"]["nmpc"])
    assert data["arm"]["identification"]["J1"]["rigs"] == 1
    n = len((runs / "episodes.jsonl").read_text().splitlines())
    assert rr.main(["--smoke", "--seeds", "1", "--runs", str(runs)]) == 0  # everything resumed: nothing added
    assert len((runs / "episodes.jsonl").read_text().splitlines()) == n
