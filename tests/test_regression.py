"""Closed-loop regression: each agent's nRMSE on one fixed episode per env against tests/data/closed_loop.json.

Regenerate (only when a change is meant to alter closed-loop behaviour, and say so in the commit):
    python tests/test_regression.py
"""

import json
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents
import nmpc_gym
from nmpc_gym.evaluation.episode import rollout
from nmpc_gym.evaluation.metrics import episode_metrics

DATA = Path(__file__).parent / "data" / "closed_loop.json"
AGENTS = ("pid", "pidnmpc", "nmpc", "snmpc", "dmc", "gnmpc", "rti", "nlmpc", "sac")
# sac ships models for the v0 envs only (it is no default agent); on the older versions the agents run at the
# horizons they had before per-plant defaults (their configs' N), so their data stays that of the old defaults
CASES = [f"{a} {e}" for e in (*nmpc_gym.ENV_IDS, *nmpc_gym.OLD_ENV_IDS) for a in AGENTS if a != "sac" or "-v0" in e]


def measure(case: str) -> dict:
    name, env_id = case.split()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium: "a newer version exists" for the old versions
        env = gym.make(env_id, reference="irregular_fixed")
    old = env_id in nmpc_gym.OLD_ENV_IDS and agents.default_horizon(name) is not None
    options = {"horizon": agents.default_horizon(name)} if old else {}
    m = episode_metrics(rollout(env, agents.make(name, env, **options), seed=0), step=False)
    return {"nrmse_worst": round(m["nrmse_worst"], 6), "diverged": m["diverged"]}


@pytest.mark.parametrize("case", CASES)
def test_closed_loop_regression(case):
    stored = json.loads(DATA.read_text())
    expected, got = stored["values"][case], measure(case)
    assert got["diverged"] == expected["diverged"]
    if not expected["diverged"]:  # a diverging run's numbers are chaotic; only the divergence is pinned
        assert got["nrmse_worst"] == pytest.approx(expected["nrmse_worst"], rel=stored["tolerance_rel"])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    values = {case: measure(case) for case in CASES}
    DATA.write_text(
        json.dumps(
            {
                "about": "worst-output nRMSE after 0.5 s, 'irregular_fixed' reference, seed 0, perfect "
                "model (tests/test_regression.py)",
                "tolerance_rel": 0.02,
                "values": values,
            },
            indent=1,
        )
        + "\n"
    )
    print(f"wrote {DATA}: {np.round([v['nrmse_worst'] for v in values.values()], 3).tolist()}")
