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

    inside = str(benchmark.ROOT / "docs" / "benchmark.json")
    assert benchmark.recorded_argv(["--json", inside, "--only", "cold"]) == [
        "--json",
        "docs/benchmark.json",
        "--only",
        "cold",
    ]
    assert benchmark.recorded_argv(["--json", "/tmp/x/cold.json"]) == ["--json", "cold.json"]


def test_every_benchmark_part_has_its_runner():
    from experiments import benchmark

    assert set(benchmark.RUNS) == set(benchmark.PARTS) and set(benchmark.OPT_IN) <= set(benchmark.PARTS)
    assert all(isinstance(part, benchmark.Part) and part.keys for part in benchmark.RUNS.values())


def test_the_recorded_file_is_read_by_every_part_it_holds(capsys):
    """docs/benchmark.json, as committed: each part whose entries it holds prints them (the record's format is the
    one the parts write), and a row without a field it needs is refused (negative control)."""
    import copy

    import pytest

    from experiments import benchmark

    record = json.loads((benchmark.ROOT / "docs" / "benchmark.json").read_text())
    held = [name for name, part in benchmark.RUNS.items() if all(k in record for k in part.keys)]
    assert set(held) >= set(benchmark.PARTS) - {"ppo-curves"}, held  # every part but the curves is recorded
    for name in held:
        benchmark.RUNS[name].show(record)
        assert capsys.readouterr().out.strip(), name
    broken = copy.deepcopy(record)
    del broken["envs"][next(iter(broken["envs"]))]["steps_per_s"]
    with pytest.raises(KeyError, match="steps_per_s"):
        benchmark.RUNS["envs"].show(broken)


def test_a_summary_measurement_runs_in_its_own_process():
    """The summary part's child process gives the interval bootstrap_ci gives here, with its cost; a bad task is
    refused naming the valid ones (the child's error comes back as the row's)."""
    import numpy as np

    from experiments.benchmark import summary
    from nmpc_gym.evaluation.metrics import bootstrap_ci

    row = summary.in_child({"what": "bootstrap", "n": 40, "statistic": "median"})
    values = np.random.default_rng(1).lognormal(-3.0, 1.0, 40)
    assert row["interval"] == list(bootstrap_ci(values, statistic="median"))
    assert row["wall_s"] > 0 and row["peak_rss_mb"] >= row["added_peak_mb"] >= 0
    bad = summary.in_child({"what": "bootstraps", "n": 40})
    assert "unknown summary measurement 'bootstraps'" in bad["error"] and "'read_rows'" in bad["error"]
