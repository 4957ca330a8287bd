"""Provenance that tells the truth: the code fingerprint in run.json, resuming refused when the code changed (and
accepted with the flag, the page then naming the files), metrics.csv's variant column, and the committed docs
free of machine paths and of claims made from a tree with changes not in its commit."""

import dataclasses
import hashlib
import json
import re
import subprocess
from pathlib import Path

import pytest

import agents
import nmpc_gym  # noqa: F401
from experiments.cli import evaluate_main
from experiments.pages import ROOT, code_note, parse_page_run, shown_path
from nmpc_gym.evaluation import provenance
from nmpc_gym.evaluation.provenance import CodeChanges, code_changes, code_fingerprint, current_code
from nmpc_gym.evaluation.report import read_rows
from nmpc_gym.evaluation.run_directory import ID_COLUMNS, RunDirectory, RunDirectoryError, check_run_code
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.spec import EvalConfig, Variant

VDP = "nmpc_gym/VanDerPol-v1"
CONFIG = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(0, 1), variants=(Variant("pid"),), duration=0.1)


def snapshot(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def code_tree(root: Path) -> Path:
    """A small tree in the checkout's layout: sources, a model and the files the fingerprint leaves out."""
    files = {
        "nmpc_gym/plant.py": "X = 1\n",
        "agents/pid.py": "K = 2\n",
        "experiments/page.py": "print('page')\n",
        "nmpc_gym/plants/arm.urdf": "<robot/>\n",
        "agents/models/ppo_X.zip": "weights",
        "agents/models/ppo_X.json": "{}",
        "agents/models/seeds/ppo_X_seed1.zip": "seed weights",
        # left out: bytecode, notes, training by-products
        "nmpc_gym/__pycache__/plant.cpython-311.pyc": "bytecode",
        "nmpc_gym/notes.txt": "notes",
        "agents/models/ppo_X_ckpt/step_1000.zip": "checkpoint",
        "agents/models/ppo_X_eval/evaluations.npz": "log",
        "agents/models/ppo_X_curve.png": "figure",
        "agents/models/ppo_X_interrupted.zip": "partial",
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """The running code is a small tree (``current_code`` reads it afresh at each call)."""
    root = code_tree(tmp_path / "code")
    monkeypatch.setattr(provenance, "current_code", lambda: code_fingerprint(root))
    return root


# -- the fingerprint ---------------------------------------------------------------------------------------------
def test_the_fingerprint_hashes_each_source_and_model_file_and_leaves_out_by_products(tmp_path):
    root = code_tree(tmp_path)
    fp = code_fingerprint(root)
    assert sorted(fp["files"]) == [
        "agents/models/ppo_X.json",
        "agents/models/ppo_X.zip",
        "agents/models/seeds/ppo_X_seed1.zip",
        "agents/pid.py",
        "experiments/page.py",
        "nmpc_gym/plant.py",
        "nmpc_gym/plants/arm.urdf",
    ]
    assert fp["files"]["agents/pid.py"] == hashlib.sha256(b"K = 2\n").hexdigest()
    (root / "agents/models/ppo_X_ckpt/step_2000.zip").write_text("another checkpoint")  # a by-product
    (root / "nmpc_gym/__pycache__/plant.cpython-311.pyc").write_text("recompiled")
    assert code_fingerprint(root) == fp
    (root / "agents/pid.py").write_text("K = 3\n")
    changed = code_fingerprint(root)
    assert changed["sha256"] != fp["sha256"]
    assert code_changes(fp, changed) == CodeChanges(changed=("agents/pid.py",))
    (root / "nmpc_gym/plant.py").unlink()
    (root / "experiments/new.py").write_text("")
    assert code_changes(fp, code_fingerprint(root)) == CodeChanges(
        changed=("agents/pid.py",), added=("experiments/new.py",), removed=("nmpc_gym/plant.py",)
    )
    assert code_changes(fp, fp) == CodeChanges() and not CodeChanges()  # the negative control
    many = CodeChanges(changed=tuple(f"m{i}.py" for i in range(25)))
    assert many.describe() == "changed " + ", ".join(f"m{i}.py" for i in range(20)) + " and 5 more"
    assert code_changes(None, fp).unknown and code_changes({"sha256": "x"}, fp).unknown  # none, or malformed


def test_the_checkout_fingerprint_covers_the_packages_and_the_shipped_models():
    fp = current_code()
    for name in ("nmpc_gym/evaluation/run_directory.py", "agents/pid.py", "experiments/cli.py"):
        assert fp["files"][name] == hashlib.sha256((ROOT / name).read_bytes()).hexdigest()
    assert "agents/models/ppo_VanDerPol-v1.zip" in fp["files"] and "agents/models/ppo_VanDerPol-v1.json" in fp["files"]
    assert not any(n.startswith("tests/") or "__pycache__" in n for n in fp["files"])


def test_every_run_directory_records_the_fingerprint(tmp_path):
    evaluate(CONFIG, tmp_path / "run", agents.make)
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["code"] == current_code() and "accepted_code" not in meta
    assert not check_run_code(tmp_path / "run")  # this code made it


# -- resuming ----------------------------------------------------------------------------------------------------
def test_a_changed_source_file_makes_resume_refuse_naming_it_and_the_flag_accepts(tmp_path, tree):
    run = tmp_path / "run"
    evaluate(CONFIG, run, agents.make)
    seen = []
    evaluate(CONFIG, run, agents.make, progress=seen.append)  # the negative control: the same code resumes
    assert len(seen) == 2 and all(s.get("skipped") for s in seen)
    before = snapshot(run)
    (tree / "agents/pid.py").write_text("K = 3\n")
    (tree / "experiments/new.py").write_text("")
    with pytest.raises(RunDirectoryError, match="changed agents/pid.py; added experiments/new.py.*re-run it") as exc:
        evaluate(CONFIG, run, agents.make)
    assert "--accept-changed-code" in str(exc.value) and "nothing was changed" in str(exc.value)
    assert snapshot(run) == before
    seen.clear()
    with RunDirectory.open(run, CONFIG, accept_changed_code=True) as rd:
        assert rd.code_changes == CodeChanges(changed=("agents/pid.py",), added=("experiments/new.py",))
        assert len(rd.done) == 2
    evaluate(CONFIG, run, agents.make, progress=seen.append, accept_changed_code=True)
    assert len(seen) == 2 and all(s.get("skipped") for s in seen)  # its episodes kept as they are
    meta = json.loads((run / "run.json").read_text())
    assert meta["code"] == json.loads(before["run.json"])["code"]  # the fingerprint of the code that made it
    assert [a["changed"] for a in meta["accepted_code"]] == [["agents/pid.py"]] * 2
    with pytest.raises(RunDirectoryError, match="changed agents/pid.py"):  # accepted once is not accepted for good
        evaluate(CONFIG, run, agents.make)
    assert "`" in code_note([run]) and "changed agents/pid.py; added experiments/new.py" in code_note([run])


def test_a_run_directory_without_a_fingerprint_is_treated_as_made_by_other_code(tmp_path):
    run = tmp_path / "run"
    evaluate(CONFIG, run, agents.make)
    meta = json.loads((run / "run.json").read_text())
    del meta["code"]
    (run / "run.json").write_text(json.dumps(meta))
    with pytest.raises(RunDirectoryError, match="no code fingerprint: made before .*re-run it"):
        evaluate(CONFIG, run, agents.make)
    assert evaluate(CONFIG, run, agents.make, accept_changed_code=True)
    assert check_run_code(run, accept_changed_code=True).unknown
    assert "no code fingerprint" in code_note(tmp_path)


def test_the_cli_refuses_names_the_files_and_with_the_flag_lists_them_in_the_summary(tmp_path, tree, capsys):
    out = tmp_path / "run"
    argv = ["--envs", VDP, "--agents", "pid", "--references", "step_fixed", "--seeds", "0", "--duration", "0.1"]
    argv += ["--workers", "1", "--no-figures", "--out", str(out)]
    assert evaluate_main(argv) == 0
    assert "other code" not in (out / "summary.md").read_text()  # the negative control
    (tree / "nmpc_gym/plant.py").write_text("X = 2\n")
    capsys.readouterr()
    assert evaluate_main(argv) == 2
    assert "changed nmpc_gym/plant.py" in capsys.readouterr().err
    assert evaluate_main([*argv, "--accept-changed-code"]) == 0
    summary = (out / "summary.md").read_text()
    assert "Made in part by other code" in summary and "changed nmpc_gym/plant.py" in summary


def test_the_rig_ready_store_refuses_other_code_too(tmp_path, tree):
    from experiments.rig_ready import Store

    Store(tmp_path / "rr")
    Store(tmp_path / "rr")  # the negative control
    (tree / "agents/pid.py").write_text("K = 4\n")
    with pytest.raises(provenance.ChangedCodeError, match="changed agents/pid.py.*re-run it"):
        Store(tmp_path / "rr")
    Store(tmp_path / "rr", accept_changed_code=True)


# -- what the pages print ----------------------------------------------------------------------------------------
def test_pages_show_paths_relative_to_the_checkout_and_take_the_flag(tmp_path):
    assert shown_path(ROOT / "runs" / "yardstick") == "runs/yardstick"
    assert shown_path(tmp_path / "elsewhere") == "elsewhere"  # outside the checkout: by name alone
    page = parse_page_run(["--accept-changed-code"], "d", "yardstick", "s")
    assert page.accept_changed_code and page.command.endswith("--accept-changed-code")
    assert not parse_page_run([], "d", "yardstick", "s").accept_changed_code


def test_a_page_of_runs_this_code_made_has_no_code_note(tmp_path):
    evaluate(CONFIG, tmp_path / "a", agents.make)
    assert code_note(tmp_path) == "" and code_note([tmp_path / "a"]) == ""


# -- metrics.csv's variant column --------------------------------------------------------------------------------
def test_metrics_hold_the_variant_column_and_old_stores_read_through_one_conversion(tmp_path):
    run = tmp_path / "run"
    config = dataclasses.replace(CONFIG, variants=(Variant("pid", label="tuned pid"),))
    evaluate(config, run, agents.make)
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[: len(ID_COLUMNS)]) == ID_COLUMNS and header[0] == "variant" and "agent" not in header
    assert {r["variant"] for r in read_rows(run)} == {"tuned pid"}
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text.replace("variant,", "agent,", 1))  # the header of an earlier version
    assert {r["variant"] for r in read_rows(run)} == {"tuned pid"}  # read in today's names
    with RunDirectory.open(run, config) as rd:
        assert len(rd.done) == 2
    assert (run / "metrics.csv").read_text() == text  # resumed: the header rewritten, the rows as they were
    (run / "metrics.csv").write_text(text.replace("variant,", "name,", 1))  # any other header: refused
    with pytest.raises(RunDirectoryError, match="unexpected columns"):
        RunDirectory.open(run, config)


# -- the committed docs ------------------------------------------------------------------------------------------
# an absolute path of a machine (not a URL's path: the character before its "/" is not a name's)
MACHINE_PATH = re.compile(r"(?<![\w.~%-])/(?:work|tmp|home|root|Users|mnt|var|opt|private|scratch|srv)/|[A-Za-z]:\\")
# a claim of changes not in the commit ("dirty": false is the claim of none)
DIRTY = re.compile(r"uncommitted|\bdirty\b", re.IGNORECASE)


def provenance_problems(name: str, text: str) -> list[str]:
    """``name:line: what`` for each line of ``text`` with a machine path or a claim of changes not committed."""
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if MACHINE_PATH.search(line):
            out.append(f"{name}:{n}: absolute machine path {MACHINE_PATH.search(line).group(0)!r}")
        if DIRTY.search(re.sub(r'"dirty":\s*false', "", line)):
            out.append(f"{name}:{n}: made from changes not in its commit ({DIRTY.search(line).group(0)!r})")
    return out


def test_the_docs_scan_finds_machine_paths_and_dirty_trees_and_passes_clean_text():
    bad = (
        "Run directories in `/work/main/runs/yardstick/`.\n"
        "commit `f0cd909794` + uncommitted changes\n"
        '"git": {"commit": "abc", "dirty": true}\n'
        "see /home/me/x and C:\\Users\\me\n"
    )
    problems = provenance_problems("page.md", bad)
    assert [p.split(": ", 1)[0] for p in problems] == ["page.md:1", "page.md:2", "page.md:3", "page.md:4"]
    assert "'/work/'" in problems[0]
    clean = (
        "Run directories in `runs/yardstick/`; see https://example.org/home/page and tests/data/x.json.\n"
        '"git": {"commit": "abc", "dirty": false}\n'
    )
    assert provenance_problems("page.md", clean) == []


def committed_docs() -> list[Path]:
    try:
        names = subprocess.run(
            ["git", "ls-files", "docs"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):  # not a git checkout: the files on disk
        return sorted(p for p in (ROOT / "docs").rglob("*") if p.is_file())
    return [ROOT / n for n in names if (ROOT / n).is_file()]


# Pages known to fail the scan until they are re-run, each with the banner its top carries. Neither can be
# re-rendered from stored episodes (this machine holds none of theirs); the entry leaves when its page is re-run.
STALE = {
    "docs/yardstick.md": "make yardstick",  # printed its run directories' machine path
    "docs/rl_offnominal.md": "make rl-offnominal",  # partly from run directories made with uncommitted changes
}


def test_no_committed_doc_shows_a_machine_path_or_comes_from_changes_not_in_its_commit():
    problems, stale = [], {}
    for path in committed_docs():
        try:
            text = path.read_text()
        except UnicodeDecodeError:  # a figure or a database
            continue
        name = str(path.relative_to(ROOT))
        found = provenance_problems(name, text)
        if name in STALE:
            stale[name] = (found, text)
        else:
            problems += found
    assert not problems, "re-render these pages from a clean tree:\n" + "\n".join(problems)
    for name, command in STALE.items():
        found, text = stale[name]
        assert found, f"{name} passes the scan now: remove it from STALE"
        assert text.startswith("# ") and f"**Stale provenance** (re-run `{command}`)" in text.splitlines()[2], name
