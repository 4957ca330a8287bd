"""One vocabulary: one meaning and one type per name, constants imported from where they
live, and run directories written in the older forms still reopen and resume (tests/legacy/)."""

import ast
import csv
import json
import shutil
import warnings
from pathlib import Path

import gymnasium as gym
import pytest

import agents
import nmpc_gym  # noqa: F401
from experiments.cli import Execution, cli_latency, evaluate_parser, run_study, sweep_main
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
LEGACY = ROOT / "tests" / "legacy"
VDP = "nmpc_gym/VanDerPol-v1"
BASE = dict(envs=(VDP,), references=("step_fixed",), seeds=(0, 1), duration=0.1)
# the matrix of tests/legacy/evaluate in today's words (make_legacy_runs.py wrote it in the older ones)
LEGACY_VARIANTS = (Variant("pid"), Variant("pid", latency=0.01), Variant("pid", measured_latency=True), Variant("zero"))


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


@pytest.mark.parametrize(
    "old, new",
    [("fixed:0.01", {"latency": 0.01}), ("0", {"latency": 0.0}), ("measured", {"measured_latency": True})],
)
def test_the_string_latency_still_works_with_a_deprecation_warning(old, new):
    with pytest.warns(DeprecationWarning, match="string latency is deprecated; write " + next(iter(new))):
        config = EvalConfig(**BASE, variants=(Variant("pid"),), latency=old)
    assert config == EvalConfig(**BASE, variants=(Variant("pid"),), **new)
    with pytest.warns(DeprecationWarning, match="Study"):
        study = Study(
            envs=(VDP,),
            agents=("pid",),
            references=("sine",),
            seeds=(0,),
            sweeps=(Sweep("noise", (0.1,)),),
            latency=old,
        )
    assert (study.latency, study.measured_latency) == (config.latency, config.measured_latency)
    if old != "0":  # "--latency 0" is a number of seconds: no deprecation
        with pytest.warns(DeprecationWarning, match="--latency .* is deprecated; write --"):
            latency = cli_latency(evaluate_parser().parse_args(["--latency", old]).latency, False)
        assert latency == (config.latency, config.measured_latency)
    with pytest.warns(DeprecationWarning, match="Variant"):
        variant = Variant("pid", latency=old)
    assert variant == Variant("pid", latency=new.get("latency"), measured_latency=new.get("measured_latency"))


def test_the_new_latency_flags_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        args = evaluate_parser().parse_args(["--latency", "0.003"])
        assert cli_latency(args.latency, args.measured_latency) == (0.003, False)
        args = evaluate_parser().parse_args(["--measured-latency"])
        assert cli_latency(args.latency, args.measured_latency) == (0.0, True)
    with pytest.raises(SystemExit):
        evaluate_parser().parse_args(["--latency", "late"])


# -- to_dict / to_json agree between Variant and EvalConfig ----------------------------------------------------
def test_to_json_is_a_string_and_to_dict_a_dict_for_both():
    variant = Variant("nmpc", options=(("horizon", 20),), mismatch=1.2, latency=0.01)
    config = EvalConfig(**BASE, variants=(variant, Variant("pid")), latency=0.005)
    for value in (variant, config):
        kind = type(value)
        assert isinstance(value.to_json(), str) and isinstance(value.to_dict(), dict)
        assert json.loads(value.to_json()) == value.to_dict()
        assert kind.from_json(value.to_json()) == value and kind.from_dict(value.to_dict()) == value
    with pytest.warns(DeprecationWarning, match="use EvalConfig.from_dict"):
        assert EvalConfig.from_json(config.to_dict()) == config


# -- failed: a bool before storage and after -------------------------------------------------------------------
def test_failed_is_a_bool_before_and_after_storage(tmp_path):
    config = EvalConfig(**BASE, variants=(Variant("zero"), Variant("pid")))
    out = tmp_path / "run"
    seen = []
    rows = evaluate(config, out, flaky_factory, progress=seen.append)
    for source in (seen, rows, read_rows(out)):
        assert sorted(type(r["failed"]).__name__ for r in source) == ["bool"] * 4, source
        assert [(r["agent"], r["seed"]) for r in source if r["failed"]] in ([("zero", 1)], [("zero", "1")])
    with RunDirectory.open(out, config) as rd:  # reopened: the failed row is dropped, the done ones are bools
        assert [r["failed"] for r in rd.done.values()] == [False] * 3
    assert list(csv.DictReader(open(out / "metrics.csv")))[0]["failed"] == "False"  # the file format is unchanged
    text = (out / "metrics.csv").read_text()
    (out / "metrics.csv").write_text(text.replace(",False,", ",yes,", 1))
    with pytest.raises(RunDirectoryError, match="line 2: the failed cell must be 'True' or 'False', got 'yes'"):
        read_rows(out)


# -- EvalConfig.variants holds Variants, Study.agents names ----------------------------------------------------
def test_eval_config_holds_variants_and_agents_is_a_deprecated_name():
    variants = (Variant("pid"), Variant("nmpc"))
    config = EvalConfig(**BASE, variants=variants)
    assert config.variants == variants
    with pytest.warns(DeprecationWarning, match="write EvalConfig\\(variants=...\\)"):
        assert EvalConfig(**BASE, agents=variants) == config
    with pytest.warns(DeprecationWarning, match="read EvalConfig.variants"):
        assert config.agents == variants
    with pytest.raises(ValueError, match="not both"):
        EvalConfig(**BASE, variants=variants, agents=variants)
    assert "variants" in config.to_dict() and "agents" not in config.to_dict()
    study = Study(envs=(VDP,), agents=("pid",), references=("sine",), seeds=(0,), sweeps=(Sweep("noise", (0.1,)),))
    assert all(isinstance(a, str) for a in study.agents)
    assert all(isinstance(v, Variant) for v in study.config(agents).variants)


# -- run directories of the older forms reopen and resume ------------------------------------------------------
def test_an_old_evaluate_run_reopens_and_resumes_without_redoing_episodes(tmp_path):
    out = tmp_path / "evaluate"
    shutil.copytree(LEGACY / "evaluate", out)
    stored = json.loads((out / "run.json").read_text())["config"]
    assert "agents" in stored and stored["latency"] == "0"  # the fixture really is in the old form
    before = (out / "metrics.csv").read_text().splitlines()
    episodes = {p.name: p.stat().st_mtime_ns for p in (out / "episodes").iterdir()}
    config = EvalConfig(**BASE, variants=LEGACY_VARIANTS)
    assert EvalConfig.from_dict(stored) == config
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # reading stored old forms is not the user's to fix
        rows = evaluate(config, out, flaky_factory, progress=seen.append)
    assert sum(bool(s.get("skipped")) for s in seen) == 7 and len(seen) == 8  # only the failed episode re-ran
    assert [(r["agent"], r["seed"]) for r in seen if not r.get("skipped")] == [("zero", 1)]
    after = (out / "metrics.csv").read_text().splitlines()
    assert after[:-1] == [line for line in before if "boom" not in line]  # done rows kept as they were
    assert len(after) == len(before) and all(isinstance(r["failed"], bool) for r in rows)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "episodes").iterdir()} == episodes  # none rewritten


def test_an_old_sweep_reopens_and_resumes_without_redoing_episodes(tmp_path, capsys):
    out = tmp_path / "sweep"
    shutil.copytree(LEGACY / "sweep", out)
    assert 'latency = "0"' in (out / "study.toml").read_text()  # the old form
    before = (out / "metrics.csv").read_text()
    study = Study(
        envs=(VDP,),
        agents=("pid",),
        references=("step_fixed",),
        seeds=(0,),
        sweeps=(Sweep("latency", (0.0, 0.01)),),
        duration=0.1,
    )
    assert run_study(study, Execution(out=out, workers=1, no_figures=True)) == 0, capsys.readouterr().err
    assert (out / "metrics.csv").read_text() == before  # nothing re-run, nothing repeated
    assert json.loads((out / "sweeps.json").read_text())[VDP]["latency"]["curves"][0]["x"] == [0.0, 0.01]
    with pytest.warns(DeprecationWarning, match="write latency=0.0"):  # the old file as a user's study file
        assert (
            sweep_main(["--study", str(out / "study.toml"), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
        )
    assert (out / "metrics.csv").read_text() == before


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


def test_the_old_latency_helpers_still_answer_with_a_deprecation_warning():
    from nmpc_gym.evaluation.spec import latency_of, parse_latency

    config = EvalConfig(**BASE, variants=(Variant("pid"),), latency=0.01)
    with pytest.warns(DeprecationWarning, match="use legacy_latency"):
        assert parse_latency("fixed:0.02") == ("fixed", 0.02) and parse_latency("measured") == ("measured", 0.0)
    with pytest.warns(DeprecationWarning, match="use latency_conditions"):
        assert latency_of(Variant("pid"), config) == ("fixed", 0.01)
