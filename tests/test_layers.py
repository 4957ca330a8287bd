"""The layering: scripts -> experiments -> agents -> nmpc_gym, one way; scripts/ are shims."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "scripts").glob("*.py"))


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports (absolute imports, at any depth: lazy imports count)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("package", ["nmpc_gym", "agents"])
def test_nothing_below_imports_the_experiments_layer(package):
    offenders = {
        str(p.relative_to(ROOT)): sorted(m for m in imported_modules(p) if m.split(".")[0] == "experiments")
        for p in (ROOT / package).rglob("*.py")
    }
    assert not {k: v for k, v in offenders.items() if v}


def test_the_experiments_layer_exists_and_imports_downwards():
    files = list((ROOT / "experiments").rglob("*.py"))
    assert len(files) >= 8
    used = set().union(*(imported_modules(p) for p in files))
    assert any(m.startswith("agents") for m in used) and any(m.startswith("nmpc_gym") for m in used)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_every_script_is_a_shim(script):
    """A shim: a docstring, the path set-up, one import from ``experiments`` and the call; no logic of its own."""
    tree = ast.parse(script.read_text())
    body = [n for n in tree.body if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
    code_lines = [ln for ln in script.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert len(code_lines) <= 10, f"{script.name} has {len(code_lines)} lines of code; move its logic to experiments/"
    assert not [n for n in body if isinstance(n, (ast.FunctionDef, ast.ClassDef, ast.For, ast.While, ast.With))]
    ours = [m for m in imported_modules(script) if m not in ("sys", "pathlib")]
    assert len(ours) == 1 and ours[0].startswith("experiments."), f"{script.name} must import one experiments module"


def test_scripts_run_their_experiment(tmp_path):
    """The shim really reaches the code: ``--help`` of each script prints its parser (one process each)."""
    import subprocess
    import sys

    for script in SCRIPTS:
        out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, cwd=tmp_path)
        assert out.returncode == 0 and "usage:" in out.stdout, (script.name, out.stderr[-500:])
