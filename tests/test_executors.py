"""The executors give the inline run's results bit for bit, and survive workers that die mid-episode."""

import csv
import os
import sys
from pathlib import Path

import pytest

import agents
from nmpc_gym.evaluation.executors import InlineExecutor, LocalPoolExecutor, make_executor
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.runner import evaluate

VDP = "nmpc_gym/VanDerPol-v1"
TIMING = ("ct_p50_ms", "ct_p95_ms", "ct_max_ms", "deadline_misses")  # measured: differ run to run


def small_config(seeds=(0, 1, 2)):
    return EvalConfig(
        envs=(VDP,),
        references=("sine", "random"),
        seeds=seeds,
        variants=(Variant("pid"), Variant("nmpc"), Variant("nmpc", mismatch=1.5)),
        duration=1.0,
    )


def results(run: Path) -> dict:
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    return {(r["variant"], r["reference"], r["seed"]): {k: v for k, v in r.items() if k not in TIMING} for r in rows}


def test_make_executor_names_the_valid_choices():
    assert isinstance(make_executor("local", 1), InlineExecutor)
    assert isinstance(make_executor("local", 2), LocalPoolExecutor)
    with pytest.raises(ValueError, match=r"unknown executor 'dask'; valid: \['local', 'ray'\]"):
        make_executor("dask")
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        LocalPoolExecutor(0)


def test_local_pool_gives_the_inline_results_bit_for_bit(tmp_path):
    evaluate(small_config(), tmp_path / "inline", agents.make)
    evaluate(small_config(), tmp_path / "pool", agents.make, executor=LocalPoolExecutor(2))
    a, b = results(tmp_path / "inline"), results(tmp_path / "pool")
    assert a == b and len(a) == 18


class DyingAgent:
    """An nmpc agent that kills its own worker process in the middle of the seed-1 episode: once (when
    ``marker`` is given, which it then writes) or every time."""

    def __init__(self, inner, marker: Path | None) -> None:
        self.inner, self.marker, self.steps, self.seed = inner, marker, 0, None

    def reset(self, *, seed=None):
        self.steps, self.seed = 0, seed
        self.inner.reset(seed=seed)

    def act(self, obs):
        self.steps += 1
        if self.seed == 1 and self.steps == 30 and (self.marker is None or not self.marker.exists()):
            if self.marker is not None:
                self.marker.write_text("died once")
            os._exit(3)  # the worker dies mid-episode, as when it is killed
        return self.inner.act(obs)

    @property
    def last_info(self):
        return self.inner.last_info


class DyingFactory:
    """agents.make, with the "nmpc" agent wrapped in a DyingAgent."""

    def __init__(self, marker: Path | None) -> None:
        self.marker = marker

    def __call__(self, name, env, **kw):
        agent = agents.make(name, env, **kw)
        return DyingAgent(agent, self.marker) if name == "nmpc" else agent


def episodes_with_a_dying_worker(tmp_path: Path, executor, always: bool) -> dict:
    factory = DyingFactory(None if always else tmp_path / "marker")
    config = EvalConfig(
        envs=(VDP,), references=("sine",), seeds=(0, 1, 2), variants=(Variant("pid"), Variant("nmpc")), duration=1.0
    )
    rows = evaluate(config, tmp_path / "run", factory, executor=executor)
    return {(r["variant"], r["seed"]): r for r in rows}


@pytest.mark.parametrize("always", [False, True])
def test_local_pool_retries_an_episode_whose_worker_died_once(tmp_path, always):
    rows = episodes_with_a_dying_worker(tmp_path, LocalPoolExecutor(2), always)
    assert len(rows) == 6
    dying = rows[("nmpc", "1")]
    if always:  # lost twice: recorded as failed, the others finished
        assert dying["failed"] is True and "died twice" in dying["error"]
    else:  # retried once and finished
        assert dying["failed"] is False and (tmp_path / "marker").read_text() == "died once"
    assert all(r["failed"] is False for k, r in rows.items() if k != ("nmpc", "1"))


@pytest.fixture(scope="module")
def ray_executor():
    ray = pytest.importorskip("ray")

    from nmpc_gym.evaluation.executors import RayExecutor

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # this test module is not importable there
    executor = RayExecutor(num_cpus=2)
    yield executor
    ray.shutdown()


def test_ray_gives_the_local_results_bit_for_bit(tmp_path, ray_executor):
    evaluate(small_config(), tmp_path / "inline", agents.make)
    evaluate(small_config(), tmp_path / "ray", agents.make, executor=ray_executor)
    assert results(tmp_path / "inline") == results(tmp_path / "ray")


@pytest.mark.parametrize("always", [False, True])
def test_ray_retries_an_episode_whose_worker_died_once(tmp_path, ray_executor, always):
    rows = episodes_with_a_dying_worker(tmp_path, ray_executor, always)
    dying = rows[("nmpc", "1")]
    if always:
        assert dying["failed"] is True and "Ray worker lost twice" in dying["error"]
    else:
        assert dying["failed"] is False and (tmp_path / "marker").read_text() == "died once"
    assert all(r["failed"] is False for k, r in rows.items() if k != ("nmpc", "1"))
