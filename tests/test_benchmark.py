"""The benchmark's JSON: a partial run merged into a recorded file replaces only its parts."""

import json


def test_merge_replaces_only_the_parts_run(tmp_path):
    from experiments import benchmark

    out = tmp_path / "benchmark.json"
    recorded = {"versions": {"numpy": "0"}, "git": {"commit": "old"}, "agents": {"kept": 1}, "envs": {"stale": 1}}
    out.write_text(json.dumps(recorded))
    assert benchmark.main(["--only", "envs", "--steps", "50", "--repeats", "1", "--json", str(out), "--merge"]) == 0
    merged = json.loads(out.read_text())
    assert merged["agents"] == {"kept": 1} and merged["git"] == {"commit": "old"}  # the file's own provenance
    assert "stale" not in merged["envs"] and set(merged["envs"]) >= {"nmpc_gym/VanDerPol-v1"}
    (run,) = merged["merged"]
    assert run["parts"] == ["envs"] and run["git"]["commit"] != "old" and run["argv"][:2] == ["--only", "envs"]
    assert run["argv"][-2:] == ["benchmark.json", "--merge"]  # a path outside the checkout: its name only
    # a second merge of the same part replaces the first run's record (it describes nothing left)
    assert benchmark.main(["--only", "envs", "--steps", "50", "--repeats", "1", "--json", str(out), "--merge"]) == 0
    assert len(json.loads(out.read_text())["merged"]) == 1
    # without --merge the file is the run alone (negative control)
    assert benchmark.main(["--only", "envs", "--steps", "50", "--repeats", "1", "--json", str(out)]) == 0
    assert "agents" not in json.loads(out.read_text())


def test_recorded_argv_holds_no_machine_path():
    from experiments import benchmark

    inside = str(benchmark.Path(benchmark.__file__).resolve().parents[1] / "docs" / "benchmark.json")
    assert benchmark.recorded_argv(["--json", inside, "--only", "cold"]) == [
        "--json",
        "docs/benchmark.json",
        "--only",
        "cold",
    ]
    assert benchmark.recorded_argv(["--json", "/tmp/x/cold.json"]) == ["--json", "cold.json"]
