"""The generated pages' shared command line (experiments.pages)."""

from pathlib import Path

import pytest

from experiments.pages import ROOT, commit_label, parse_page_run

PAGE_MODULES = ("results", "yardstick")


@pytest.mark.parametrize("name", PAGE_MODULES)
def test_a_smoke_run_never_writes_into_docs(name):
    page = parse_page_run(["--smoke"], "d", name, "h")
    assert page.runs == ROOT / "runs" / f"{name}_smoke" and page.docs == ROOT / "runs" / f"{name}_smoke" / "docs"
    full = parse_page_run(["--workers", "1"], "d", name, "h")
    assert (full.runs, full.docs, full.workers, full.command) == (
        ROOT / "runs" / name,
        ROOT / "docs",
        1,
        "--workers 1 --executor local",
    )
    given = parse_page_run(["--smoke", "--docs", "/tmp/x", "--runs", "/tmp/y"], "d", name, "h")
    assert (given.docs, given.runs) == (Path("/tmp/x"), Path("/tmp/y"))


def test_an_unknown_executor_is_refused_by_name(capsys):
    with pytest.raises(SystemExit):
        parse_page_run(["--executor", "slurm"], "d", "results", "h")
    assert "invalid choice: 'slurm'" in capsys.readouterr().err


def test_commit_label():
    assert commit_label({"commit": "0123456789abcdef", "dirty": False}) == "0123456789"
    assert commit_label({"commit": "0123456789abcdef", "dirty": True}) == "0123456789 + uncommitted changes"
