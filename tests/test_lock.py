"""The locked dev/CI environment (requirements.lock) agrees with pyproject.toml's ranges and the Makefile's extras."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"


def read_lock(text: str) -> tuple[dict[str, Version], list[str]]:
    """The pins of a lock ({canonical name: version}) and the extras its header names."""
    pins: dict[str, Version] = {}
    extras: list[str] = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if line.startswith("# extras:"):
            extras = [e.strip() for e in line.split(":", 1)[1].split(",")]
        if not line or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if m is None:
            raise ValueError(f"requirements.lock line {n} is not 'name==version': {line!r}")
        name = canonicalize_name(m.group(1))
        if name in pins:
            raise ValueError(f"requirements.lock pins {name} twice (line {n})")
        pins[name] = Version(m.group(2))
    return pins, extras


def lock_problems(pyproject: dict, pins: dict[str, Version], extras: list[str]) -> list[str]:
    """Every requirement of the project, of the extras ``extras`` and of its build, checked against the pins."""
    project = pyproject["project"]
    unknown = sorted(set(extras) - set(project["optional-dependencies"]))
    problems = [f"the lock names unknown extras {unknown}"] if unknown else []
    required = [*project["dependencies"], *pyproject["build-system"]["requires"]]
    for extra in extras:
        required += project["optional-dependencies"].get(extra, [])
    for text in required:
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{req.name} ({text!r}) is not in requirements.lock")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{req.name}: requirements.lock has {pins[name]}, outside pyproject's range {text!r}")
    return problems


@pytest.fixture(scope="module")
def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_lock_agrees_with_pyproject(pyproject):
    pins, extras = read_lock(LOCK.read_text())
    assert lock_problems(pyproject, pins, extras) == []


def test_lock_covers_every_extra_make_setup_installs(pyproject):
    _, extras = read_lock(LOCK.read_text())
    makefile = (ROOT / "Makefile").read_text()
    make_extras = re.search(r"^EXTRAS := (\S+)$", makefile, re.M)
    assert make_extras is not None, "the Makefile sets EXTRAS (what make setup, lock and test-latest install)"
    assert extras == make_extras.group(1).split(",")
    assert set(extras) == set(pyproject["project"]["optional-dependencies"]), "every extra is locked and tested"
    assert "torch" in read_lock(LOCK.read_text())[0], "torch's CPU build is locked too"


def test_a_lock_out_of_step_names_the_package(pyproject):
    """Negative controls: a pin outside its range, a missing pin, a malformed line."""
    pins, extras = read_lock(LOCK.read_text())
    old = dict(pins, numpy=Version("1.20"))
    assert any(p.startswith("numpy: requirements.lock has 1.20") for p in lock_problems(pyproject, old, extras))
    missing = {k: v for k, v in pins.items() if k != "optuna"}
    assert any("optuna" in p and "not in requirements.lock" in p for p in lock_problems(pyproject, missing, extras))
    with pytest.raises(ValueError, match="line 1 is not 'name==version'"):
        read_lock("numpy>=1.24\n")
    with pytest.raises(ValueError, match="pins numpy twice"):
        read_lock("numpy==2.0\nNumPy==2.1\n")


def test_results_record_whether_they_come_from_the_lock(tmp_path):
    import importlib.metadata as md

    from nmpc_gym.evaluation.provenance import lock_status, versions

    assert "environment" in versions()
    numpy = md.version("numpy")
    lock = tmp_path / "requirements.lock"
    lock.write_text(f"# header\nnumpy=={numpy}\n")
    assert lock_status(lock) == "requirements.lock"
    lock.write_text("numpy==1.0.0\nno-such-package==1.0\n")
    assert lock_status(lock) == (
        f"not the lock: 2 package(s) differ, numpy {numpy} (lock 1.0.0), no-such-package missing (lock 1.0)"
    )
    assert lock_status(tmp_path / "absent.lock") == "no lock"
