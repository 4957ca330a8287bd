"""Gymnasium-style docstring tables generated from a ``Plant``, so an env's documentation cannot go stale.

``document_env`` decorates an env class (a ``TrackingEnv`` subclass with ``PLANT`` set) at definition time:
it appends to the sections of the class docstring

* ``## Action Space``: one row per input (name, unit, limits, the params field holding the limit);
* ``## Observation Space``: one row per state (name, unit, bounds) and one per output for the reference
  preview block;
* ``## Rewards``: the stage-cost weights;
* ``## Starting State``: the nominal state and the half-widths of the initial-state distribution;
* ``## Arguments``: every keyword argument the constructor accepts (read from its signature, so
  ``gym.make(id, **kwargs)`` and the table agree), with its default and meaning, and the shape of the named
  references (``Plant.references``).

Everything is read from the plant record (``nmpc_gym/plants/*.py``) and from the constructor's signature;
the descriptions of the shared keyword arguments live in ``ARGUMENTS``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np

from nmpc_gym.plants.base import Plant
from nmpc_gym.references import BASE_REFERENCES

T = TypeVar("T", bound=type)

UNDOCUMENTED = "(undocumented)"

# The shared keyword arguments of ``TrackingEnv``; ``{params}`` and ``{references}`` are filled in per plant.
ARGUMENTS: dict[str, str] = {
    "params": "the plant, a frozen `{params}` (SI units): the true plant and the task's nominal params the agents "
    "build their models from; for a *model mismatch* give an agent other `model_params`, for a different "
    "*true plant* with nominal models use `randomize` with a one-point range (docs/evaluation.md, Vocabulary)",
    "reference": "a named reference ({references}); a mixture `{{name: weight}}` (one name drawn per reset); "
    "a callable `r(t)`; or an array of samples (one row per period, the last row held). The families "
    '"step", "sine", "irregular", "random" draw one member per reset from `env.np_random`; the '
    '`*_fixed` ones and "chirp" are the same for every seed (shapes in `nmpc_gym.references`)',
    "preview": "number of future reference samples in the observation",
    "dt": "control period [s] (zero-order hold)",
    "substeps": "RK4 steps per control period",
    "duration": "episode length [s]; the episode is truncated after it",
    "initial_state_range": "half-widths of the uniform initial-state distribution around the nominal state "
    "(per state or scalar)",
    "measurement_noise": "standard deviation of Gaussian noise on the observed state (per state or scalar)",
    "input_disturbance": "constant offset added to the plant input from `disturbance_start` on (per input or scalar)",
    "disturbance_start": "time [s] from which `input_disturbance` acts",
    "disturbance_range": "disturbance randomisation: at every reset each input's constant disturbance is "
    "`input_disturbance` plus a uniform draw in +-this fraction of its limit (in [0, 1]; drawn after the params; "
    '`info["input_disturbance"]` holds it)',
    "randomize": "domain randomisation: `{{field: (low, high)}}` draws each params field as a factor of its "
    "nominal value, uniformly, at every reset (limit fields excluded: they set the action space)",
    "latency": "each input is applied this long [s] after the measurement it was computed from, exactly (the "
    "integration sub-step containing the switch is split there into two RK4 steps; up to 1e-9 s is none); the "
    "inputs applied so far are held meanwhile; at most the episode's duration (with the rig's latency)",
    "realism": "the rig: None (ideal), a `nmpc_gym.realism.Realism`, a `RigFamily` (a rig drawn per reset), a "
    'preset ("ideal", "lab", "harsh", "flexible", "rig") or the dict form of either; every effect off by default '
    "(docs/envs.md, The rig)",
    "dynamics": 'None or "truth": the plant of truth; "compiled": the compiled closed-form model (what the '
    "batched env steps)",
    "render_mode": 'None, "rgb_array" (numpy rasteriser) or "human" (pygame, the `render` extra)',
}


def _num(value: float) -> str:
    return f"{float(value):.6g}"


def _table(header: tuple[str, ...], rows: Sequence[tuple[Any, ...]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def action_table(plant: Plant) -> list[str]:
    """Markdown rows of the action space: one per input, limits of the nominal params."""
    u_max = plant.u_max(plant.params_type())
    rows = [
        (str(i), f"`{name}`", _num(-u_max[i]), _num(u_max[i]), unit, f"`{field}`")
        for i, (name, unit, field) in enumerate(
            zip(plant.input_names, plant.input_units, plant.limit_fields, strict=True)
        )
    ]
    return _table(("Num", "Action", "Min", "Max", "Unit", "Limit field"), rows)


def observation_table(plant: Plant) -> list[str]:
    """Markdown rows of the observation space: the states, then the reference preview block."""
    limit = np.asarray(plant.state_limit, float)
    rows = [
        (str(i), f"`{name}`", _num(-limit[i]), _num(limit[i]), unit)
        for i, (name, unit) in enumerate(zip(plant.state_names, plant.state_units, strict=True))
    ]
    for i, (name, unit, k) in enumerate(zip(plant.output_names, plant.output_units, plant.output_index, strict=True)):
        num = f"{plant.nx} + {plant.ny} j + {i}" if plant.ny > 1 else f"{plant.nx} + j"
        rows.append((num, f"reference of `{name}` at t + j dt, j = 0..preview", _num(-limit[k]), _num(limit[k]), unit))
    return _table(("Num", "Observation", "Min", "Max", "Unit"), rows)


def sensing_lines(plant: Plant) -> list[str]:
    """What the observation's state is (``task.sensing``, a ``nmpc_gym.task.Sensing``), on the ideal env and on the
    plant's rig family (its lab rig's declared values, not an episode's draw)."""
    from nmpc_gym import realism as rigs
    from nmpc_gym.envs.base import declared_sensing

    nx = len(plant.state_names)
    lines = [
        "Sensing (`env.unwrapped.task.sensing`, what the agents' default estimator reads): exact by default; "
        "`measurement_noise=`, `latency=` and `realism=` declare theirs."
    ]
    if plant.rig is not None:
        family = rigs.resolve("rig", plant)
        declared = declared_sensing(family, plant, 0.01, np.zeros(nx), 0.0)
        lines[0] += f' With `realism="rig"` (the rig id), its lab rig\'s: {declared.describe()}.'
    return lines


def reward_table(plant: Plant) -> list[str]:
    """Markdown rows of the stage-cost weights (reward = -cost)."""
    rows = [(f"Q: `{n}`", _num(w)) for n, w in zip(plant.output_names, plant.output_weights, strict=True)]
    rows += [(f"R: `{n}`", _num(w)) for n, w in zip(plant.input_names, plant.input_weights, strict=True)]
    return _table(("Weight", "Value"), rows)


def starting_state_table(plant: Plant) -> list[str]:
    """Markdown rows of the initial-state distribution (uniform, nominal state +- half-width)."""
    rows = [
        (f"`{name}`", _num(x0), _num(h), unit)
        for name, x0, h, unit in zip(
            plant.state_names, plant.nominal_state, plant.initial_state_range, plant.state_units, strict=True
        )
    ]
    return _table(("State", "Nominal", "Half-width", "Unit"), rows)


def reference_table(plant: Plant) -> list[str]:
    """Markdown rows of the named references' shape per output (``Plant.references``)."""
    ref = plant.references
    rows = [
        (f"`{name}`", _num(op), _num(a), _num(s), _num(h), unit)
        for name, op, a, s, h, unit in zip(
            plant.output_names,
            ref.operating_point,
            ref.amplitude,
            ref.start,
            ref.step_size,
            plant.output_units,
            strict=True,
        )
    ]
    note = (
        f"Named references per output: centred on the operating point; amplitude A of the sine "
        f'({_num(ref.sine_frequency)} Hz when fixed) and of the irregular signal, half-range of "random"; '
        f"the step from its start by the step size at {_num(ref.step_time)} s when fixed (the families draw "
        "sizes, times, frequencies and phases around these)."
    )
    return [note, "", *_table(("Output", "Operating point", "Amplitude A", "Step start", "Step size", "Unit"), rows)]


def keyword_arguments(cls: type) -> list[inspect.Parameter]:
    """The keyword arguments ``cls(**kwargs)`` (and so ``gym.make(id, **kwargs)``) accepts, in order.

    Walks the classes whose ``__init__`` forwards ``**kwargs`` to its parent; ``plant`` is left out when
    the class fixes ``PLANT``.
    """
    seen: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        signature = inspect.signature(vars(klass)["__init__"])
        forwards = False
        for p in list(signature.parameters.values())[1:]:
            if p.kind is p.VAR_KEYWORD:
                forwards = True
            elif p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name not in seen:
                seen[p.name] = p
        if not forwards:
            break
    if getattr(cls, "PLANT", None) is not None:
        seen.pop("plant", None)
    return list(seen.values())


_PLANT_DEFAULTS: dict[str, Callable[[Plant], str]] = {
    "params": lambda plant: f"`{plant.params_type.__name__}()`",
    "substeps": lambda plant: f"{plant.substeps} (the plant's)",
    "initial_state_range": lambda plant: ", ".join(_num(v) for v in plant.initial_state_range) + " (the plant's)",
}


def _default(name: str, value: Any, plant: Plant) -> str:
    if value is inspect.Parameter.empty:
        return "required"
    if value is None and name in _PLANT_DEFAULTS:
        return _PLANT_DEFAULTS[name](plant)
    return f"`{value!r}`"


def arguments_table(cls: type, plant: Plant, extra: Mapping[str, str] | None = None) -> list[str]:
    """Markdown rows of every keyword argument of ``cls``: name, default, meaning."""
    descriptions = {**ARGUMENTS, **(extra or {})}
    references = ", ".join(f'"{name}"' for name in (*BASE_REFERENCES, *plant.paths(plant.params_type())))
    rows = []
    for p in keyword_arguments(cls):
        text = descriptions.get(p.name, UNDOCUMENTED)
        text = text.format(params=plant.params_type.__name__, references=references)
        rows.append((f"`{p.name}`", _default(p.name, p.default, plant), text))
    return _table(("Argument", "Default", "Meaning"), rows)


def _append_to_section(lines: list[str], section: str, block: list[str]) -> list[str]:
    heading = f"## {section}"
    if heading not in lines:
        raise ValueError(f"the docstring has no {heading!r} section (Gymnasium's env docstring sections)")
    start = lines.index(heading)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    while end > start + 1 and not lines[end - 1].strip():
        end -= 1
    return lines[:end] + ["", *block] + lines[end:]


def env_docstring(cls: type, plant: Plant, doc: str, arguments: Mapping[str, str] | None = None) -> str:
    """``doc`` (a Gymnasium-sectioned docstring) with the generated tables appended to their sections."""
    lines = inspect.cleandoc(doc).splitlines()
    for section, block in (
        ("Action Space", action_table(plant)),
        ("Observation Space", [*observation_table(plant), "", *sensing_lines(plant)]),
        ("Rewards", reward_table(plant)),
        ("Starting State", starting_state_table(plant)),
        ("Arguments", [*arguments_table(cls, plant, arguments), "", *reference_table(plant)]),
    ):
        lines = _append_to_section(lines, section, block)
    return "\n".join(lines).rstrip() + "\n"


def document_env(cls: T | None = None, *, arguments: Mapping[str, str] | None = None) -> Any:
    """Class decorator: append the generated tables to the env class's docstring (see the module docstring).

    Args:
        cls: the env class (a ``TrackingEnv`` subclass with ``PLANT`` set).
        arguments: descriptions of the class's own keyword arguments beyond the shared ``ARGUMENTS``.
    """

    def apply(klass: T) -> T:
        plant = getattr(klass, "PLANT", None)
        if not isinstance(plant, Plant):
            raise ValueError(f"{klass.__name__}.PLANT must be a nmpc_gym.plants.Plant to document it, got {plant!r}")
        klass.__doc__ = env_docstring(klass, plant, klass.__doc__ or "", arguments)
        return klass

    return apply if cls is None else apply(cls)
