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
    # without --merge the file is the run alone (negative control)
    assert benchmark.main(["--only", "envs", "--steps", "50", "--repeats", "1", "--json", str(out)]) == 0
    assert "agents" not in json.loads(out.read_text())
