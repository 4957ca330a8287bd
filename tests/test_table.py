"""metrics.csv by column (``table.Table``, ``report.read_rows``): every cell reads back as the file's text, in
a fraction of the memory of a list of dicts, and a repeated episode is still refused at its first repeat."""

import csv
import math
import tracemalloc

import pytest

from nmpc_gym.evaluation import table as T
from nmpc_gym.evaluation.report import read_rows
from nmpc_gym.evaluation.run_directory import RunDirectoryError
from nmpc_gym.evaluation.spec import Variant

ODD_NUMBERS = ["nan", "inf", "-inf", "-0.0", "1e-300", "5e-324", "0.1", "1.7976931348623157e+308", "-3"]
ODD_TEXTS = ["", "-0", "1_000", " 1", "NaN", "1.50", "0x10", 'a "quoted", cell', "1e5"]


def metrics_csv(path, n, odd=True):
    """A metrics.csv of n rows: the identity columns, floats, ints, flags, an error column that is mostly
    empty, and (odd) cells whose text is not a number's repr."""
    fields = ["variant", "env", "reference", "seed", "spec", "failed", "error", "rmse_0", "steps", "late"]
    with open(path / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for i in range(n):
            agent = ("pid", "zero")[i % 2]
            w.writerow(
                {
                    "variant": agent,
                    "env": "nmpc_gym/VanDerPol-v1",
                    "reference": "sine",
                    "seed": i // 2,
                    "spec": Variant(agent).to_json(),
                    "failed": i % 97 == 0,
                    "error": "ValueError: x, y" if i % 97 == 0 else "",
                    "rmse_0": (ODD_NUMBERS + ODD_TEXTS)[i % 18] if odd and i % 5 == 0 else 0.1 * i / 3,
                    "steps": i % 50,
                    "late": i if i < T.CHUNK else f"text {i}",  # numbers, then text after the first chunk
                }
            )
    return path


def test_every_cell_reads_back_as_its_text(tmp_path):
    run = metrics_csv(tmp_path, T.CHUNK + 3000)
    with open(run / "metrics.csv", newline="") as fh:
        expected = [dict(r, failed=r["failed"] == "True") for r in csv.DictReader(fh)]  # failed reads as a bool
    rows = read_rows(run)
    assert len(rows) == len(expected)
    for got, want in zip(rows, expected, strict=True):
        assert got == want and dict(got) == want
    r = rows[5]
    assert r["rmse_0"] == "5e-324" and rows[15]["rmse_0"] == "0x10" and rows[45]["rmse_0"] == ""
    assert rows[0]["failed"] is True and rows[1]["failed"] is False
    assert r.get("nope") is None and "spec" in r and "nope" not in r and len(r) == 10
    with pytest.raises(KeyError, match="nope"):
        r["nope"]
    assert rows[T.CHUNK + 1]["late"] == f"text {T.CHUNK + 1}" and rows[T.CHUNK - 1]["late"] == str(T.CHUNK - 1)
    assert math.isnan(float(rows[0]["rmse_0"]))


def test_a_row_of_another_width_is_named(tmp_path):
    metrics_csv(tmp_path, 10)
    with open(tmp_path / "metrics.csv", "a") as fh:
        fh.write("pid,nmpc_gym/VanDerPol-v1,sine\n")
    with pytest.raises(RunDirectoryError, match=r"metrics.csv line 12 has 3 cells, the header 10"):
        read_rows(tmp_path)


def test_the_first_repeated_episode_is_refused(tmp_path):
    run = metrics_csv(tmp_path, 40, odd=False)
    lines = (run / "metrics.csv").read_text().splitlines(keepends=True)
    (run / "metrics.csv").write_text("".join(lines[:30] + [lines[9], lines[3]] + lines[30:] + [lines[3]]))
    with pytest.raises(RunDirectoryError, match=r"line 31 repeats the episode VanDerPol-v1__sine__s4__pid of line 10"):
        read_rows(run)
    (run / "metrics.csv").write_text("".join(lines))  # negative control: the rows as written
    assert len(read_rows(run)) == 40


def test_a_table_takes_a_fraction_of_the_dicts_memory(tmp_path):
    run = metrics_csv(tmp_path, 20_000, odd=False)
    tracemalloc.start()
    with open(run / "metrics.csv", newline="") as fh:
        dicts = list(csv.DictReader(fh))
    held_dicts = tracemalloc.get_traced_memory()[0]
    del dicts
    tracemalloc.stop()
    tracemalloc.start()
    rows = read_rows(run)
    held_rows = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert len(rows) == 20_000 and held_rows < held_dicts / 4, (held_rows, held_dicts)


def test_a_header_alone_has_no_rows(tmp_path):
    (tmp_path / "metrics.csv").write_text("agent,env,reference,seed,spec\n")
    assert read_rows(tmp_path) == []
