"""The direction of imports (DESIGN.md): agents -> nmpc_gym, never back; inside nmpc_gym, plants build on dynamics.

Read from the source with ``ast`` (every import statement, also lazy ones inside functions and those under
``TYPE_CHECKING``), so a cycle cannot hide behind an import that happens not to run. What an import really
loads (its whole chain) is checked in a fresh interpreter (``sys.modules``); and each compiled kernel is
defined by its owner, the physics package by none of the controllers' or the env's.
"""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(path: Path, package: str) -> set[str]:
    """The absolute module names imported anywhere in a source file of ``package`` (relative imports resolved)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # `from pkg import submodule`
    return names


def sources(package: str) -> list[Path]:
    """The source files of a package (all its modules) or of one module."""
    path = ROOT / package.replace(".", "/")
    files = [path.with_suffix(".py")] if path.with_suffix(".py").is_file() else sorted(path.rglob("*.py"))
    assert files, f"no source files under {package}"
    return files


def offenders(package: str, forbidden: tuple[str, ...]) -> dict[str, list[str]]:
    out = {}
    for path in sources(package):
        owner = ".".join(path.relative_to(ROOT).parts[:-1])
        bad = sorted(
            m for m in imported_modules(path, owner) if any(m == f or m.startswith(f + ".") for f in forbidden)
        )
        if bad:
            out[str(path.relative_to(ROOT))] = bad
    return out


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("nmpc_gym", ("agents", "scripts", "tests")),
        ("nmpc_gym.dynamics", ("nmpc_gym.plants", "nmpc_gym.envs", "nmpc_gym.task", "nmpc_gym.evaluation")),
        ("nmpc_gym.plants", ("nmpc_gym.envs", "nmpc_gym.task", "nmpc_gym.evaluation")),
        ("agents", ("scripts", "tests")),
    ],
)
def test_imports_go_one_way(package, forbidden):
    assert offenders(package, forbidden) == {}, f"{package} must not import {forbidden}"


def test_the_checker_sees_lazy_and_type_checking_imports(tmp_path):
    src = tmp_path / "probe.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from nmpc_gym.plants.base import Plant\n"
        "def f():\n    import agents.dmc_core\n    from . import envs\n"
    )
    names = imported_modules(src, "nmpc_gym")
    assert {"nmpc_gym.plants.base", "agents.dmc_core", "nmpc_gym.envs"} <= names


# -- what an import loads (a fresh interpreter's sys.modules) --------------------------------------------------
HEAVY = ("pinocchio", "torch", "stable_baselines3", "casadi", "ray", "matplotlib", "pygame")


def loaded(statements: str, watched: tuple[str, ...]) -> list[str]:
    """The modules of ``watched`` (or their submodules) in ``sys.modules`` after running ``statements`` in a fresh
    interpreter with this checkout first on the path."""
    code = (
        f"import json, sys\n{statements}\n"
        f"print(json.dumps(sorted({{m.split('.')[0] if m.split('.')[0] in {watched!r} else m for m in sys.modules "
        f"if any(m == w or m.startswith(w + '.') for w in {watched!r})}})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.parametrize(
    ("module", "forbidden"),
    [
        # the agents' contract: no env, no harness, no agent, no heavy binding (gymnasium itself is loaded by the
        # package's env registration in nmpc_gym/__init__.py, not by the contract)
        ("nmpc_gym.task", ("nmpc_gym.envs", "nmpc_gym.evaluation", "agents", *HEAVY)),
        (
            "agents",
            ("experiments", *HEAVY),
        ),  # torch/SB3 with an RL agent, CasADi with a full NMPC, Pinocchio with the arm
        ("nmpc_gym.plants", ("nmpc_gym.envs", *HEAVY)),
    ],
)
def test_an_import_loads_no_heavy_binding(module, forbidden):
    assert loaded(f"import {module}", forbidden) == []


def test_pinocchio_loads_when_the_arms_plant_of_truth_is_built():
    """The positive control of the check above: building the arm's Pinocchio model loads it (and only that)."""
    build = "import agents, gymnasium as gym; gym.make('nmpc_gym/TwoLinkArm-v0')"
    assert loaded(build, HEAVY) == ["pinocchio"]
    assert (
        loaded("import agents, gymnasium as gym; gym.make('nmpc_gym/TwoLinkArm-v0', dynamics='compiled')", HEAVY) == []
    )


# -- kernels belong to their owners (DESIGN.md) -----------------------------------------------------------------
OWNED_KERNELS = {
    "pid_step": "agents/pid.py",
    "closed_loop_rollouts": "agents/pidnmpc.py",
    "reference_input_excess": "agents/nmpc.py",
    "shooting_sensitivities": "agents/gnmpc.py",
    "period_step": "nmpc_gym/envs/step.py",
    "observe_row": "nmpc_gym/envs/step.py",
    "observe_rows": "nmpc_gym/envs/step.py",
}


def defined_functions(path: Path) -> set[str]:
    """Every function and method a source file defines (at any depth)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}


def test_the_physics_package_knows_no_controller():
    """nmpc_gym/dynamics defines none of the controllers' or the env's kernels (nor a method of that name on
    ``Model``) and imports neither agents nor envs; each kernel is defined by its owner, in its ``KERNELS``."""
    physics = set().union(*(defined_functions(p) for p in sources("nmpc_gym.dynamics")))
    assert physics & set(OWNED_KERNELS) == set()
    assert offenders("nmpc_gym.dynamics", ("agents", "nmpc_gym.envs")) == {}
    for name, path in OWNED_KERNELS.items():
        assert name in defined_functions(ROOT / path), (name, path)
        tree = ast.parse((ROOT / path).read_text())
        listed = [
            ast.literal_eval(n.value)
            for n in tree.body
            if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "KERNELS" for t in n.targets)
        ]
        assert listed and name in listed[0], f"{path} must list {name} in its KERNELS"
