"""The horizon page's rule (experiments.horizons): hold on every family, keep the median, then the shortest."""

import pytest

from experiments import horizons


def rows(values, reference="sine"):
    return [
        {
            "failed": False,
            "diverged": "False",
            "nrmse_worst": repr(v),
            "rmse_worst": repr(v),
            "ct_p50_ms": "0.1",
            "ct_p95_ms": "0.2",
        }
        for v in values
    ]


def entry(h, per_family):
    fam = {f: horizons.group_stats(rows(v, f), f) for f, v in per_family.items()}
    return (h, horizons.holds(fam), sum(s["n_above"] for s in fam.values()), 0.1 * h, fam)


def test_the_rule_needs_no_tail_a_kept_median_and_then_takes_the_shortest():
    typical = [0.05, 0.06, 0.055, 0.07, 0.065, 0.045, 0.058, 0.062, 0.052, 0.06]
    trapped = typical[:9] + [1.5]  # one seed loses the reference
    sluggish = [5 * v for v in typical]  # no tail, but five times worse everywhere
    fams = horizons.FAMILIES
    summary = [
        entry(0.2, {f: (trapped if f == "sine" else typical) for f in fams}),
        entry(0.3, {f: sluggish for f in fams}),
        entry(0.5, {f: typical for f in fams}),
        entry(1.0, {f: typical for f in fams}),
    ]
    assert [x[1] for x in summary] == [False, True, True, True]  # the trapped seed fails 0.2 s
    assert summary[0][2] == 1 and summary[0][4]["sine"]["share_above"] == 0.1
    good, choice = horizons.choose(summary, 1.0)
    assert [x[0] for x in good] == [0.5, 1.0] and choice[0] == 0.5  # 0.3 s holds but is uniformly worse
    assert horizons.median_costs(summary, summary[1]) == {f: pytest.approx(5.0) for f in fams}
    # when every horizon that holds costs median, the one that costs least (not a uniformly awful short one)
    awful = entry(0.1, {f: [20 * v for v in typical] for f in fams})
    good, choice = horizons.choose([awful, *summary[:2]], 1.0)
    assert good == [] and choice[0] == 0.3
    good, choice = horizons.choose([summary[0], awful], 1.0)  # holds only 20x worse than the best median: no default
    assert good == [] and choice is None
    none, nothing = horizons.choose([summary[0]], 1.0)
    assert none == [] and nothing is None
    # a failed episode does not hold either
    fam = {
        f: horizons.group_stats(
            rows(typical)
            + [
                {
                    "failed": True,
                    "diverged": "False",
                    "nrmse_worst": "",
                    "rmse_worst": "",
                    "ct_p50_ms": "",
                    "ct_p95_ms": "",
                }
            ],
            f,
        )
        for f in fams
    }
    assert not horizons.holds(fam)
    # near-perfect tracking: 3x a median of 1e-4 is no lost reference (the floor), but the literal count sees it
    dust = horizons.group_stats(rows([1e-3] * 9 + [0.02]), "sine")
    assert dust["n_above"] == 0 and dust["n_above_literal"] == 1


def test_a_default_fits_the_preview():
    """A horizon beyond the env's preview is measured but no candidate; with a longer preview it is."""
    typical = [0.05, 0.06, 0.055, 0.07, 0.065, 0.045, 0.058, 0.062, 0.052, 0.06]
    trapped = typical[:9] + [1.5]
    fams = horizons.FAMILIES
    summary = [
        entry(0.5, {f: (trapped if f == "sine" else typical) for f in fams}),
        entry(1.5, dict.fromkeys(fams, typical)),
    ]
    assert horizons.choose(summary, 1.0) == ([], None)
    assert horizons.choose(summary, 1.5)[1][0] == 1.5


def test_the_floor_is_where_tracking_is_lost():
    """gnmpc's 0.072 at a 0.006 median tracks (not a tail); 0.15 has lost the reference (a tail)."""
    close = [0.006] * 9
    assert horizons.FLOOR == 0.1
    assert horizons.group_stats(rows(close + [0.072]), "sine")["n_above"] == 0
    assert horizons.group_stats(rows(close + [0.15]), "sine")["n_above"] == 1


def test_the_agents_page_holds_the_generated_default_horizons():
    """docs/agents.md's table is generated from Plant.horizons (python scripts/horizons.py --agents-table)."""
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "agents.md").read_text()
    assert horizons.agents_page(page) == page, "regenerate: python scripts/horizons.py --agents-table"
    stale = page.replace(horizons.TABLE_END, "| `nmpc` | 9 s | 9 s | 9 s | 9 s |\n" + horizons.TABLE_END)
    assert stale != page and horizons.agents_page(stale) == page  # a stale table is rewritten (and would fail)
