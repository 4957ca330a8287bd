"""One vocabulary: one meaning and one type per name (the latency a float in seconds, ``EvalConfig`` holds
variants), constants imported from where they live, and no deprecated aliases."""

import ast
import csv
import json
import warnings
from pathlib import Path

import gymnasium as gym
import pytest

import agents
import nmpc_gym  # noqa: F401
from experiments.cli import evaluate_parser
from nmpc_gym.evaluation.report import read_rows
from nmpc_gym.evaluation.run_directory import RunDirectory, RunDirectoryError
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.scenario import make_env
from nmpc_gym.evaluation.spec import EvalConfig, Variant, latency_conditions
from nmpc_gym.evaluation.study import Study, Sweep
from nmpc_gym.plants.vanderpol import VanDerPolParams
from nmpc_gym.references import FAMILIES, FIXED
from test_evaluation import flaky_factory  # "zero" fails on seed 1 mid-episode

ROOT = Path(__file__).resolve().parents[1]
VDP = "nmpc_gym/VanDerPol-v1"
BASE = dict(envs=(VDP,), references=("step_fixed",), seeds=(0, 1), duration=0.1)


# -- latency: a float in seconds everywhere, measured_latency a bool -------------------------------------------
def test_latency_is_seconds_in_every_layer():
    study = Study(
        envs=(VDP,), agents=("pid",), references=("step_fixed",), seeds=(0,), sweeps=(Sweep("latency", (0.0, 0.01)),)
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # the library speaks the new vocabulary itself
        config = study.config(agents)
    assert isinstance(study.latency, float) and isinstance(config.latency, float) and config.measured_latency is False
    late = config.variants[-1]
    assert late.latency == 0.01 and type(late.latency) is float and late.name == "pid latency fixed:0.01"
    env = make_env(VDP, "step_fixed", late, config)
    assert env.unwrapped.latency == 0.01 == latency_conditions(late, config)[0]  # the gym.make keyword, same unit
    assert gym.make(VDP, latency=0.01).unwrapped.latency == 0.01
    measured = EvalConfig(**BASE, variants=(Variant("pid"),), measured_latency=True)
    assert latency_conditions(Variant("pid"), measured) == (0.0, True)
    assert latency_conditions(Variant("pid", latency=0.02), measured) == (0.02, False)  # a variant's own, wholly
    assert Variant("pid", measured_latency=True).name == "pid latency measured"
    for bad in (-0.01, float("nan"), "soon"):
        with pytest.raises(ValueError, match="latency must be"):
            Variant("pid", latency=bad)
    with pytest.raises(ValueError, match="measured_latency must be True or False"):
        EvalConfig(**BASE, variants=(Variant("pid"),), measured_latency="yes")


@pytest.mark.parametrize("text", ["fixed:0.01", "0", "measured"])
def test_a_string_latency_is_refused_in_every_layer(text):
    with pytest.raises(ValueError, match="latency must be"):
        EvalConfig(**BASE, variants=(Variant("pid"),), latency=text)
    with pytest.raises(ValueError, match="latency must be"):
        Study(envs=(VDP,), agents=("pid",), references=("sine",), seeds=(0,), sweeps=(Sweep("noise", (0.1,)),),
              latency=text)  # fmt: skip
    with pytest.raises(ValueError, match="latency must be"):
        Variant("pid", latency=text)
    with pytest.raises(ValueError, match="latency must be"):
        EvalConfig.from_dict({**EvalConfig(**BASE, variants=(Variant("pid"),)).to_dict(), "latency": text})


def test_the_latency_flags():
    args = evaluate_parser().parse_args(["--latency", "0.003"])
    assert (args.latency, args.measured_latency) == (0.003, False)
    args = evaluate_parser().parse_args(["--measured-latency"])
    assert (args.latency, args.measured_latency) == (0.0, True)
    for text in ("late", "fixed:0.01", "measured"):
        with pytest.raises(SystemExit):
            evaluate_parser().parse_args(["--latency", text])


# -- to_dict / to_json agree between Variant and EvalConfig ----------------------------------------------------
def test_to_json_is_a_string_and_to_dict_a_dict_for_both():
    variant = Variant("nmpc", options=(("horizon", 20),), mismatch=1.2, latency=0.01)
    config = EvalConfig(**BASE, variants=(variant, Variant("pid")), latency=0.005)
    for value in (variant, config):
        kind = type(value)
        assert isinstance(value.to_json(), str) and isinstance(value.to_dict(), dict)
        assert json.loads(value.to_json()) == value.to_dict()
        assert kind.from_json(value.to_json()) == value and kind.from_dict(value.to_dict()) == value
    with pytest.raises(TypeError):  # from_json reads the string to_json returns, not its dict
        EvalConfig.from_json(config.to_dict())


# -- failed: a bool before storage and after -------------------------------------------------------------------
def test_failed_is_a_bool_before_and_after_storage(tmp_path):
    config = EvalConfig(**BASE, variants=(Variant("zero"), Variant("pid")))
    out = tmp_path / "run"
    seen = []
    rows = evaluate(config, out, flaky_factory, progress=seen.append)
    for source in (seen, rows, read_rows(out)):
        assert sorted(type(r["failed"]).__name__ for r in source) == ["bool"] * 4, source
        assert [(r["variant"], r["seed"]) for r in source if r["failed"]] in ([("zero", 1)], [("zero", "1")])
    with RunDirectory.open(out, config) as rd:  # reopened: the failed row is dropped, the done ones are bools
        assert [r["failed"] for r in rd.done.values()] == [False] * 3
    assert list(csv.DictReader(open(out / "metrics.csv")))[0]["failed"] == "False"  # the file format is unchanged
    text = (out / "metrics.csv").read_text()
    (out / "metrics.csv").write_text(text.replace(",False,", ",yes,", 1))
    with pytest.raises(RunDirectoryError, match="line 2: the failed cell must be 'True' or 'False', got 'yes'"):
        read_rows(out)


# -- EvalConfig.variants holds Variants, Study.agents names ----------------------------------------------------
def test_eval_config_holds_variants():
    variants = (Variant("pid"), Variant("nmpc"))
    config = EvalConfig(**BASE, variants=variants)
    assert config.variants == variants and not hasattr(config, "agents")
    with pytest.raises(TypeError, match="agents"):
        EvalConfig(**BASE, agents=variants)
    with pytest.raises(ValueError, match="needs variants="):
        EvalConfig(**BASE)
    assert "variants" in config.to_dict() and "agents" not in config.to_dict()
    with pytest.raises(ValueError, match=r"unknown EvalConfig key\(s\) \['agents'\]"):
        EvalConfig.from_dict({**config.to_dict(), "agents": config.to_dict()["variants"]})
    study = Study(envs=(VDP,), agents=("pid",), references=("sine",), seeds=(0,), sweeps=(Sweep("noise", (0.1,)),))
    assert all(isinstance(a, str) for a in study.agents)
    assert all(isinstance(v, Variant) for v in study.config(agents).variants)


# -- constants defined once ------------------------------------------------------------------------------------
def _string_sets(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and node.elts:
            if all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
                yield node.lineno, {e.value for e in node.elts}


def retyped_references(path: Path) -> list[str]:
    """Where ``path`` binds FAMILIES / FIXED or types out nmpc_gym.references' families or fixed trajectories."""
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        out += [
            f"{path.name}:{node.lineno} binds {t.id}"
            for t in targets
            if isinstance(t, ast.Name) and t.id in ("FAMILIES", "FIXED")
        ]
    for line, names in _string_sets(tree):
        if names == set(FAMILIES) or (names <= set(FIXED) and len(names) >= len(FIXED) - 1):
            out.append(f"{path.name}:{line} types out {sorted(names)}")
    return out


def test_reference_sets_are_defined_once_and_imported():
    modules = sorted((ROOT / "experiments").rglob("*.py"))
    assert len(modules) > 5
    found = [hit for path in modules for hit in retyped_references(path)]
    assert found == [], f"import FAMILIES / FIXED from nmpc_gym.references instead: {found}"


def test_the_horizon_page_reads_van_der_pols_limit_and_dt():
    from experiments import horizons

    tree = ast.parse((ROOT / "experiments" / "horizons.py").read_text())
    numbers = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and type(n.value) is float]
    texts = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    assert 0.01 not in numbers and not hasattr(horizons, "DT")  # the period is the env's
    assert not any(f"limit ({VanDerPolParams().u_limit:g})" in t for t in texts)  # the limit is the plant's
    assert horizons.nominal_dt() == gym.make(VDP).unwrapped.dt


def _is_failed_cell(node: ast.AST) -> bool:
    if isinstance(node, ast.Subscript):
        return isinstance(node.slice, ast.Constant) and node.slice.value == "failed"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get":
        return bool(node.args) and isinstance(node.args[0], ast.Constant) and node.args[0].value == "failed"
    return False


def test_no_caller_tests_failed_against_a_string():
    hits = []
    for package in ("nmpc_gym", "agents", "experiments", "scripts"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Compare):
                    sides = [node.left, *node.comparators]
                    if any(map(_is_failed_cell, sides)) and any(
                        isinstance(s, ast.Constant) and isinstance(s.value, str) for s in sides
                    ):
                        hits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert hits == [], f"a row's failed is a bool (before storage and after): {hits}"


def warns_deprecation(source: str) -> bool:
    """``source`` calls ``warnings.warn(..., DeprecationWarning, ...)``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "warn":
            values = [*node.args, *(k.value for k in node.keywords)]
            if any(isinstance(v, ast.Name) and v.id == "DeprecationWarning" for v in values):
                return True
    return False


def test_no_deprecated_aliases_are_kept():
    """No version was released, so the packages carry one name per thing: none issues a DeprecationWarning."""
    old = 'def old(x):\n    warnings.warn("old is deprecated", DeprecationWarning, stacklevel=2)\n    return x\n'
    assert warns_deprecation(old) and not warns_deprecation(old.replace("DeprecationWarning", "UserWarning"))
    hits = [
        str(path.relative_to(ROOT))
        for package in ("nmpc_gym", "agents", "experiments", "scripts")
        for path in sorted((ROOT / package).rglob("*.py"))
        if warns_deprecation(path.read_text())
    ]
    assert hits == [], f"deprecated aliases: {hits}"
