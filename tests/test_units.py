"""The packages' units stay small: no function or method in nmpc_gym/, agents/ or experiments/ longer than
MAX_LINES lines or taking more than MAX_PARAMETERS parameters, and no module importing another distribution's
private module (read from the source with ``ast``, nothing imported)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nmpc_gym", "agents", "experiments")
MAX_LINES = 100  # from ``def`` to the last line, docstring included
MAX_PARAMETERS = 16  # every parameter of the signature: self, positional, keyword-only, *args and **kwargs

# Today's offenders in the modules another change is reworking (nmpc_gym/envs/*, nmpc_gym/realism.py and
# nmpc_gym/task.py: the kernels' argument lists become records, TrackingEnv.__init__ takes one conditions spec),
# each with its (lines, parameters) as measured when it was listed. An offender listed here may shrink but not
# grow; one that no longer offends must leave the list (the test says so), and no other file may have any.
ALLOWED = {
    "nmpc_gym/envs/base.py:TrackingEnv.__init__": (143, 18),
}
ALLOWED_FILES = ("nmpc_gym/envs/", "nmpc_gym/realism.py", "nmpc_gym/task.py")


def parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = node.args
    return len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)


def functions(tree: ast.Module):
    """(qualified name, node) of every function and method of a module, nested ones included."""

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                yield prefix + child.name, child
                yield from walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, prefix + child.name + ".")
            else:
                yield from walk(child, prefix)

    yield from walk(tree, "")


def offenders(source: str, path: str) -> dict[str, tuple[int, int]]:
    """``{"path:qualified name": (lines, parameters)}`` of the functions of ``source`` above either bound."""
    out = {}
    for name, node in functions(ast.parse(source)):
        lines, params = node.end_lineno - node.lineno + 1, parameters(node)
        if lines > MAX_LINES or params > MAX_PARAMETERS:
            out[f"{path}:{name}"] = (lines, params)
    return out


def package_files():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_function_is_too_long_or_takes_too_many_parameters():
    found = {}
    for file in package_files():
        found.update(offenders(file.read_text(), file.relative_to(ROOT).as_posix()))
    new = {k: v for k, v in found.items() if k not in ALLOWED}
    grown = {
        k: (v, ALLOWED[k]) for k, v in found.items() if k in ALLOWED and (v[0] > ALLOWED[k][0] or v[1] > ALLOWED[k][1])
    }
    gone = sorted(set(ALLOWED) - set(found))
    listing = "\n".join(f"  {k}: {lines} lines, {params} parameters" for k, (lines, params) in sorted(new.items()))
    assert not new, (
        f"above {MAX_LINES} lines or {MAX_PARAMETERS} parameters (file:function: lines, parameters):\n{listing}"
    )
    assert not grown, f"allowed offenders that grew, now (lines, parameters) against the listed: {grown}"
    assert not gone, f"no longer offending, remove them from ALLOWED: {gone}"
    assert all(k.startswith(ALLOWED_FILES) for k in ALLOWED), "the allow-list is for the modules under rework only"


def test_the_check_finds_a_long_function_and_a_long_signature():
    """Negative control: a function of MAX_LINES + 1 lines, one of MAX_PARAMETERS + 1 parameters (self and **kw
    counted), a method and a nested function are each found by their qualified names; the bounds themselves pass."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES - 1))
    names = ", ".join(f"a{i}" for i in range(MAX_PARAMETERS - 2))
    source = (
        f"def long():\n{body}\n    return 0\n\n"  # MAX_LINES + 1 lines
        f"def fits():\n{body}\n\n"  # MAX_LINES lines
        f"class C:\n    def wide(self, {names}, x, **kw):\n        pass\n\n"  # MAX_PARAMETERS + 1 parameters
        f"    def ok(self, {names}, *a):\n        pass\n\n"  # MAX_PARAMETERS parameters
        f"def outer():\n    def inner(*, {names}, b, c, d):\n        pass\n"
    )
    assert offenders(source, "m.py") == {
        "m.py:long": (MAX_LINES + 1, 0),
        "m.py:C.wide": (2, MAX_PARAMETERS + 1),
        "m.py:outer.inner": (2, MAX_PARAMETERS + 1),
    }


def private_imports(source: str) -> list[str]:
    """Modules of other distributions that ``source`` imports by a private path (a part starting with "_")."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        elif isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        else:
            continue
        for module in modules:
            parts = module.split(".")
            if parts[0] not in PACKAGES and any(p.startswith("_") and p != "__future__" for p in parts):
                out.append(module)
    return out


def test_no_module_imports_a_private_module_of_another_distribution():
    found = {f.relative_to(ROOT).as_posix(): m for f in package_files() if (m := private_imports(f.read_text()))}
    assert not found, f"private modules of other distributions imported (their layout may change any release): {found}"
    # negative control: the import streams.py once had is found; a public one and our own private modules are not
    assert private_imports("from numba.np.random._constants import ki_double") == ["numba.np.random._constants"]
    assert private_imports("import numpy.random\nfrom nmpc_gym.envs._x import y\nfrom . import _z") == []
