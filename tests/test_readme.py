import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quickstart_commands():
    text = (ROOT / "README.md").read_text()
    block = text.split("## Quickstart", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [line.split("#")[0].strip() for line in block.strip().splitlines()]


def test_readme_quickstart_is_two_make_targets_and_ci_runs_the_test_one():
    cmds = quickstart_commands()
    assert cmds == ["make demo", "make test"]
    makefile = (ROOT / "Makefile").read_text()
    for target in ("demo", "test"):
        assert re.search(rf"^{target}: setup$", makefile, re.M)
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_evaluate_script_is_importable_and_thin(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "evaluate.py"),
            "--envs",
            "nmpc_gym/VanDerPol-v0",
            "--agents",
            "pid",
            "--references",
            "sine_fixed",
            "--seeds",
            "0",
            "--duration",
            "1",
            "--workers",
            "1",
            "--no-figures",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "Evaluation summary" in out.stdout and (tmp_path / "run" / "metrics.csv").is_file()
