"""The env docstrings' Gymnasium sections agree with the plant records and the constructors' signatures."""

import inspect
import re

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.docs import UNDOCUMENTED, keyword_arguments

SECTIONS = (
    "Description",
    "Action Space",
    "Observation Space",
    "Rewards",
    "Starting State",
    "Episode End",
    "Arguments",
    "Version History",
)


def env_class(env_id):
    entry = gym.spec(env_id).entry_point
    module, name = entry.split(":")
    return getattr(__import__(module, fromlist=[name]), name)


def section(doc, title):
    return doc.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def table(doc, title, which=0):
    """Rows of the ``which``-th markdown table in one section, as lists of cell strings (header and rule dropped)."""
    tables, current = [], []
    for line in section(doc, title).splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in tables[which][2:]]


def number(cell):
    return float(cell)


@pytest.fixture(params=nmpc_gym.ENV_IDS)
def env_cls(request):
    return env_class(request.param)


def test_every_gymnasium_section_is_there_in_order(env_cls):
    doc = env_cls.__doc__
    positions = [doc.index(f"## {s}\n") for s in SECTIONS]
    assert positions == sorted(positions)


def test_action_table_matches_the_plant(env_cls):
    plant = env_cls.PLANT
    u_max = plant.u_max(plant.params_type())
    rows = table(env_cls.__doc__, "Action Space")
    assert len(rows) == plant.nu
    for i, row in enumerate(rows):
        assert row[0] == str(i)
        assert row[1] == f"`{plant.input_names[i]}`"
        assert number(row[2]) == pytest.approx(-u_max[i], rel=1e-5)
        assert number(row[3]) == pytest.approx(u_max[i], rel=1e-5)
        assert row[4] == plant.input_units[i]
        assert row[5] == f"`{plant.limit_fields[i]}`"
    env = env_cls()
    np.testing.assert_allclose(env.action_space.high, [number(r[3]) for r in rows], rtol=1e-5)
    env.close()


def test_observation_table_matches_the_plant_and_the_space(env_cls):
    plant = env_cls.PLANT
    rows = table(env_cls.__doc__, "Observation Space")
    assert len(rows) == plant.nx + plant.ny
    for i in range(plant.nx):
        assert rows[i][1] == f"`{plant.state_names[i]}`"
        assert number(rows[i][3]) == pytest.approx(plant.state_limit[i], rel=1e-5)
        assert rows[i][4] == plant.state_units[i]
    for i, k in enumerate(plant.output_index):
        row = rows[plant.nx + i]
        assert f"`{plant.state_names[k]}`" in row[1]
        assert number(row[3]) == pytest.approx(plant.state_limit[k], rel=1e-5)
    env = env_cls(preview=3)
    high = env.observation_space.high
    np.testing.assert_allclose(high[: plant.nx], [number(r[3]) for r in rows[: plant.nx]], rtol=1e-5)
    np.testing.assert_allclose(
        high[plant.nx :].reshape(4, plant.ny), np.tile([number(r[3]) for r in rows[plant.nx :]], (4, 1)), rtol=1e-5
    )
    env.close()


def test_reward_and_starting_state_tables_match_the_plant(env_cls):
    plant = env_cls.PLANT
    weights = [number(r[1]) for r in table(env_cls.__doc__, "Rewards")]
    assert weights == pytest.approx(list(plant.output_weights) + list(plant.input_weights), rel=1e-5)
    start = table(env_cls.__doc__, "Starting State")
    assert [number(r[1]) for r in start] == pytest.approx(plant.nominal_state, rel=1e-5)
    assert [number(r[2]) for r in start] == pytest.approx(plant.initial_state_range, rel=1e-5)


def test_reference_table_matches_the_plant(env_cls):
    plant = env_cls.PLANT
    ref = plant.references
    rows = table(env_cls.__doc__, "Arguments", which=1)
    assert [r[0] for r in rows] == [f"`{n}`" for n in plant.output_names]
    for column, values in ((1, ref.operating_point), (2, ref.amplitude), (3, ref.start), (4, ref.step_size)):
        assert [number(r[column]) for r in rows] == pytest.approx(values, rel=1e-5)


def test_every_keyword_gym_make_accepts_is_documented(env_cls):
    documented = {re.fullmatch(r"`(\w+)`", row[0]).group(1): row[2] for row in table(env_cls.__doc__, "Arguments")}
    accepted = {p.name for p in keyword_arguments(env_cls)}
    # independent of keyword_arguments: the shared constructor's own signature, and the class's own
    shared = set(inspect.signature(TrackingEnv.__init__).parameters) - {"self", "plant"}
    own = {
        p.name
        for p in inspect.signature(env_cls.__init__).parameters.values()
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name not in ("self", "plant")
    }
    assert shared | own <= accepted
    assert set(documented) == accepted
    assert all(text and text != UNDOCUMENTED for text in documented.values())


def test_an_undocumented_keyword_shows_as_undocumented():
    from nmpc_gym.envs.docs import env_docstring
    from nmpc_gym.plants import PENDULUM

    class Extra(TrackingEnv):
        """x

        ## Action Space
        ## Observation Space
        ## Rewards
        ## Starting State
        ## Arguments
        """

        PLANT = PENDULUM

        def __init__(self, *, new_knob: int = 1, **kwargs):
            super().__init__(**kwargs)

    doc = env_docstring(Extra, PENDULUM, Extra.__doc__)
    assert ["`new_knob`", "`1`", UNDOCUMENTED] in table(doc, "Arguments")
