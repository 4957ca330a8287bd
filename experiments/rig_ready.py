"""Generate docs/rig_ready.md: the lab workflow on the rig families, per agent of ``AGENTS`` (``make rig-ready``).

    python scripts/rig_ready.py [--runs runs/rig_ready] [--docs docs] [--seeds 5] [--smoke]

For each plant with a rig (pendulum, arm), each reference family and seed, the rig that ``reset(seed)`` draws is
first identified from an experiment on it (``nmpc_gym.identification.identify``: observations and commands only),
then every agent of ``AGENTS`` (PID and the model-based agents) runs on it four ways:

* ``naive``: state feedback on the observed state, no delay compensation, the nominal model, PID without its
  derivative filter (what the agents did by default before the rig-ready defaults; ``estimator="none",
  delay_compensation=0``, ``derivative_cutoff=0``);
* ``rig-ready``: the defaults (``estimator="auto"``: the estimator and delay compensation the task's declared
  sensing picks), the nominal model;
* ``lab workflow``: the defaults with the identified model (``agents.make(..., identified=result)``: its params,
  its measured delay compensated, its dead zone inverted);
* ``true model``: the same with the rig's true equivalent model, delay and dead zone (``identification.oracle``:
  the upper bound of the lab workflow; the check that identification loses little);
* ``lab workflow, offset-free``: the lab workflow with ``estimator="offset_free"`` in place of the plain Kalman
  filter ``auto`` picks (the agents that offer it), and ``lab workflow, process noise 0.01``: with the filter's
  earlier process noise (the default is 0.005): the measurements behind those choices.

Each against the same agent's default on the ideal env (same reference and seed). Every episode and every
identification is stored under ``--runs`` as it finishes; a rerun resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import agents
import nmpc_gym  # noqa: F401  (registers the envs)
from experiments.pages import add_accept_argument, code_note, commit_label, shown_path, versions_text
from experiments.sim_to_real import BREAKS, FLOOR, PLANTS, TV_BOUND
from nmpc_gym import identification
from nmpc_gym import realism as rigs
from nmpc_gym.evaluation.episode import rollout
from nmpc_gym.evaluation.metrics import episode_metrics
from nmpc_gym.evaluation import provenance
from nmpc_gym.evaluation.provenance import ChangedCodeError, check_code, git_commit
from nmpc_gym.references import FAMILIES

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ("pid", "pidnmpc", "snmpc", "nmpc", "gnmpc", "rti", "dmc")
NOT_ON = {"pendulum": ("dmc",)}  # classic DMC needs an open-loop stable plant (docs/agents.md)
ROWS = (
    "naive",
    "rig-ready",
    "lab workflow",
    "true model",
    "lab workflow, offset-free",
    "lab workflow, process noise 0.01",
)
# the rows behind the defaults' choices: the offset-free filter in place of the plain one (the agents that offer
# it), and the plain filter's earlier process noise (the model-based agents)
OFFSET_FREE, NOISE = ROWS[4], ROWS[5]
SEEDS = 10  # rigs per reference family (4 families: 40 rigs per plant)
ID_DURATION = 20.0  # [s] of identification experiment per rig
ID_FIELDS = {"pendulum": ("m", "b"), "arm": ("J1", "J2", "b1", "b2", "fc1", "fc2")}
# why an agent does not survive even with the true model: the rig family with one group of effects removed
WITHOUT = {
    "torque-speed line": ("no_load_speed",),
    "actuator lag": ("actuator_lag",),
    "Stribeck friction": ("static_ratio", "stribeck_velocity"),
    "encoder + velocity estimate": ("encoder_counts", "velocity", "velocity_cutoff"),
    "latency + sensor delay": ("latency", "sensor_delay"),
    "jitter + overruns": ("jitter", "overrun_probability"),
    "input resolution": ("input_resolution",),
}


def options(agent: str, row: str, result: Any, true: Any) -> dict[str, Any]:
    """``agents.make`` keywords of one row."""
    based = agents.is_model_based(agent)
    if row == "naive":
        return {"estimator": "none", "delay_compensation": 0.0} if based else {"derivative_cutoff": 0.0}
    if row == "rig-ready":
        return {}
    if row == "lab workflow":
        return {"identified": result}
    if row == OFFSET_FREE:
        return {"identified": result, "estimator": "offset_free"}
    if row == NOISE:
        return {"identified": result, "process_noise": 0.01}
    out: dict[str, Any] = {"dead_zone": true.dead_zone}
    if based:
        out.update(model_params=true.params, delay_compensation=true.delay)
    return out


def family_without(plant: Any, fields: tuple[str, ...]) -> rigs.RigFamily:
    """The plant's rig family with ``fields`` at their ideal values (neither drawn nor in the base rig)."""
    rig = plant.rig
    ideal = {f: getattr(rigs.IDEAL, f) for f in fields}
    ranges = {k: v for k, v in rig.ranges.items() if k not in fields}
    return rigs.RigFamily(dataclasses.replace(rig.lab, **ideal), ranges, tuple(f for f in rig.log if f not in fields))


def scores(env: gym.Env, agent: Any, reference: str, seed: int) -> dict[str, float]:
    """The page's error (RMSE on steps, nRMSE otherwise; inf when the episode diverged) and TV per step."""
    m = episode_metrics(rollout(env, agent, seed), reference == "step")
    err = math.inf if m["diverged"] else m["rmse_worst" if reference == "step" else "nrmse_worst"]
    tv = max(v for k, v in m.items() if k.startswith("total_variation_")) / max(m["steps"] - 1, 1)
    return {"error": float(err), "tv": float(tv)}


class Store:
    """The run directory: ``run.json`` (commit, versions, code fingerprint), ``episodes.jsonl`` (one line per
    finished episode) and ``identified/*.json``.

    Reopening a directory that other code made (its fingerprint differs from the running code's, or it has none)
    raises ``provenance.ChangedCodeError`` naming the files, unless ``accept_changed_code``.
    """

    def __init__(self, root: Path, accept_changed_code: bool = False) -> None:
        self.root = root
        run = root / "run.json"
        if run.is_file():
            check_code(repr(shown_path(root)), json.loads(run.read_text()).get("code"), accept_changed_code)
        (root / "identified").mkdir(parents=True, exist_ok=True)
        if not run.is_file():
            meta = {"git": git_commit(), "versions": versions_text(), "code": provenance.current_code()}
            run.write_text(json.dumps(meta, indent=1))
        self.episodes = root / "episodes.jsonl"
        self.done: dict[str, dict[str, Any]] = {}
        if self.episodes.is_file():
            for line in self.episodes.read_text().splitlines():
                if line.strip():
                    row = json.loads(line)
                    self.done[row["key"]] = row

    def add(self, row: dict[str, Any]) -> None:
        with self.episodes.open("a") as f:
            f.write(json.dumps(row) + "\n")
        self.done[row["key"]] = row

    def identified(self, plant: str, rig_id: str, reference: str, seed: int) -> identification.IdentificationResult:
        path = self.root / "identified" / f"{plant}_{reference}_{seed}.json"
        if path.is_file():
            return identification.load(path)
        env = gym.make(rig_id, reference=reference)
        result = identification.identify(env, fields=ID_FIELDS[plant], seed=seed, duration=ID_DURATION)
        path.write_text(result.to_json())
        return result


def run(store: Store, seeds: int, smoke: bool) -> float:
    t0 = time.perf_counter()
    for plant, (ideal_id, rig_id, _) in PLANTS.items():
        for reference in FAMILIES[:1] if smoke else FAMILIES:
            for seed in range(seeds):
                result = store.identified(plant, rig_id, reference, seed)
                true = identification.oracle(gym.make(rig_id, reference=reference), seed)
                for agent in AGENTS:
                    if agent in NOT_ON.get(plant, ()):
                        continue
                    for row in ("ideal",) + ROWS:
                        key = f"{plant}|{agent}|{row}|{reference}|{seed}"
                        skip = (row == OFFSET_FREE and agent not in agents.OFFSET_FREE_AGENTS) or (
                            row == NOISE and not agents.is_model_based(agent)
                        )
                        if key in store.done or skip:
                            continue
                        env_id = ideal_id if row == "ideal" else rig_id
                        env = gym.make(env_id, reference=reference, **smoke_duration(smoke))
                        opts = {} if row == "ideal" else options(agent, row, result, true)
                        values = scores(env, agents.make(agent, env, **opts), reference, seed)
                        store.add({"key": key, "plant": plant, "agent": agent, "row": row, "reference": reference,
                                   "seed": seed, **values})  # fmt: skip
                print(f"{plant} {reference} seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    for plant, (ideal_id, _, record) in PLANTS.items():
        failing = [a for a, rows in survival(store, plant).items() if not rows["true model"]["survives"]]
        for label, fields in WITHOUT.items():
            family = family_without(record, fields)
            for reference in FAMILIES[:1] if smoke else FAMILIES:
                for seed in range(seeds):
                    for agent in failing:
                        key = f"{plant}|{agent}|true model, without {label}|{reference}|{seed}"
                        if key in store.done:
                            continue
                        env = gym.make(ideal_id, reference=reference, realism=family, **smoke_duration(smoke))
                        true = identification.oracle(env, seed)
                        agent_ = agents.make(agent, env, **options(agent, "true model", None, true))
                        row = f"true model, without {label}"
                        values = scores(env, agent_, reference, seed)
                        store.add({"key": key, "plant": plant, "agent": agent, "row": row, "reference": reference,
                                   "seed": seed, **values})  # fmt: skip
        print(f"{plant}: effects removed for {failing} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return time.perf_counter() - t0


def smoke_duration(smoke: bool) -> dict[str, float]:
    return {"duration": 1.0} if smoke else {}


# -- the page ---------------------------------------------------------------------------------------------------
def g(x: float) -> str:
    if not math.isfinite(x):
        return "∞" if x > 0 else "–"
    return f"{x:.3g}"


def survival(store: Store, plant: str, rows: tuple[str, ...] = ROWS) -> dict[str, dict[str, dict[str, float]]]:
    """{agent: {row: the page's numbers}}: median per-seed error ratio (rig / ideal), median error, TV ratio of the
    medians, failures, worst ratio, and whether it survives (the sim-to-real page's bounds)."""
    by: dict[tuple[str, str], dict[tuple[str, int], dict[str, Any]]] = {}
    for r in store.done.values():
        if r["plant"] == plant:
            by.setdefault((r["agent"], r["row"]), {})[(r["reference"], r["seed"])] = r
    out: dict[str, dict[str, dict[str, float]]] = {}
    for agent in AGENTS:
        ideal = by.get((agent, "ideal"))
        if not ideal:
            continue
        for row in rows:
            rig = by.get((agent, row), {})
            keys = sorted(set(ideal) & set(rig))
            if not keys:
                continue
            e_i = np.array([ideal[k]["error"] for k in keys])
            e_r = np.array([rig[k]["error"] for k in keys])
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = e_r / e_i
            fails = int(np.sum(~np.isfinite(e_r)))
            tv_i = float(np.median([ideal[k]["tv"] for k in keys]))
            tv_r = float(np.median([rig[k]["tv"] for k in keys]))
            med_ratio, med_err = float(np.median(ratio)), float(np.median(e_r))
            ok = fails == 0 and (med_ratio <= BREAKS or med_err <= FLOOR) and tv_r <= TV_BOUND * tv_i
            out.setdefault(agent, {})[row] = {
                "ideal_error": float(np.median(e_i)), "rig_error": med_err, "ratio": med_ratio,
                "worst_ratio": float(np.max(ratio)), "tv_ratio": tv_r / tv_i if tv_i > 0 else math.nan,
                "failed": fails, "episodes": len(keys), "survives": bool(ok),
            }  # fmt: skip
    return out


def identification_table(store: Store, plant: str) -> dict[str, Any]:
    """Per fitted quantity, the error of the identified against the true equivalent model
    (``identification.errors``: relative for the params and the gain, of u_max for the dead zone; the delay in ms):
    the median of its size, the worst (signed) and the number of rigs."""
    errors: dict[str, list[float]] = {}
    rig_id = PLANTS[plant][1]
    for path in sorted((store.root / "identified").glob(f"{plant}_*.json")):
        _, reference, seed = path.stem.rsplit("_", 2)
        result = identification.load(path)
        true = identification.oracle(gym.make(rig_id, reference=reference), int(seed))
        values = {**identification.errors(result, true), "delay": 1e3 * (result.delay - true.delay)}
        for name, v in values.items():
            errors.setdefault(name, []).append(float(v))
    return {
        n: {"median": float(np.median(np.abs(e))), "worst": float(e[int(np.argmax(np.abs(e)))]), "rigs": len(e)}
        for n, e in errors.items()
    }


def identification_lines(plant_data: dict[str, Any]) -> list[str]:
    lines = ["| quantity | error (median size) | worst | rigs |", "|---|---|---|---|"]
    for name, v in plant_data["identification"].items():
        if name == "delay":
            cells = f"{v['median']:.2f} ms | {v['worst']:+.2f} ms"
        elif name.startswith("dead_zone"):
            cells = f"{100 * v['median']:.2f} % of u_max | {100 * v['worst']:+.2f} % of u_max"
        else:
            cells = f"{100 * v['median']:.1f} % | {100 * v['worst']:+.1f} %"
        lines.append(f"| {name} | {cells} | {v['rigs']} |")
    return lines


def render(store: Store, wall_s: float, seeds: int) -> tuple[str, dict[str, Any]]:
    info = json.loads((store.root / "run.json").read_text())
    n = len(store.done)
    out = [
        "# The lab workflow on the rig",
        "",
        f"*Generated by `make rig-ready` (`python scripts/rig_ready.py --seeds {seeds}`): {n} episodes, "
        f"{len({p.stem for p in (store.root / 'identified').glob('*.json')})} identified rigs, {wall_s / 60:.1f} min "
        f"on this machine; commit {commit_label(info['git'])}; {info['versions']}."
        + (f" {note}" if (note := code_note([store.root])) else "")
        + "*",
        "",
    ]
    data: dict[str, Any] = {}
    summary: list[str] = []
    for plant in PLANTS:
        table = survival(store, plant)
        data[plant] = {"agents": table, "identification": identification_table(store, plant)}
        for row in ROWS:
            ok = [a for a in table if table[a].get(row, {}).get("survives")]
            data[plant].setdefault("survivors", {})[row] = ok
        summary.append(
            f"- **{plant}**: "
            + "; ".join(
                f"{row}: {len(data[plant]['survivors'][row])} of {len(table)} survive"
                + (f" ({', '.join(data[plant]['survivors'][row])})" if data[plant]["survivors"][row] else "")
                for row in ROWS
            )
            + "."
        )
    out += [
        "## What it found",
        "",
        f"An agent *survives* the rig when its median per-seed error is within {BREAKS:g}x its ideal-env error "
        f"(or below {FLOOR:g}), its input total variation within {TV_BOUND:g}x, with no failure (the "
        "[sim-to-real page](sim_to_real.md)'s bounds), over 4 reference families x "
        f"{seeds} rigs each per plant.",
        "",
        *summary,
        "",
        "Rows: *naive* = state feedback on the observed state with the nominal model (PID: no derivative filter); "
        '*rig-ready* = the defaults (`estimator="auto"`: a Kalman filter on the declared quantised positions and '
        "delay compensation over the declared latency; PID: its derivative filtered at 5 Hz); *lab workflow* = the "
        "defaults with the identified model (`agents.make(name, env, identified=identify(env))`: its params, its "
        "measured delay, its dead zone inverted); *true model* = the same with the rig's true equivalent model (the "
        "upper bound); *lab workflow, offset-free* and *lab workflow, process noise 0.01* = the lab workflow with the"
        " offset-free filter instead of the plain one, or with the plain filter's earlier process noise (the "
        "measurements behind the defaults).",
        "",
    ]
    for plant in PLANTS:
        table = data[plant]["agents"]
        out += [f"## {plant}", "", "| agent | row | ideal error | rig error | rig / ideal (median per seed) | worst | "
                "TV ratio | failed | survives |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for agent, rows in table.items():
            for row, v in rows.items():
                out.append(
                    f"| {agent} | {row} | {g(v['ideal_error'])} | {g(v['rig_error'])} | {g(v['ratio'])} | "
                    f"{g(v['worst_ratio'])} | {g(v['tv_ratio'])} | {v['failed']} of {v['episodes']} | "
                    f"{'**yes**' if v['survives'] else 'no'} |"
                )
        ablation = survival(store, plant, tuple(f"true model, without {label}" for label in WITHOUT))
        if ablation:
            data[plant]["without"] = ablation
            out += ["", f"What keeps the agents that fail with the true model from surviving on the {plant}: the same "
                    "row on the rig family with one group of effects removed (rig / ideal error, median per seed; "
                    "TV ratio; **bold**: survives without it):", "",
                    "| agent | " + " | ".join(WITHOUT) + " |", "|---|" + "---|" * len(WITHOUT)]  # fmt: skip
            for agent, rows in ablation.items():
                cells = []
                for label in WITHOUT:
                    v = rows.get(f"true model, without {label}")
                    cell = "–" if v is None else f"{g(v['ratio'])} / TV {g(v['tv_ratio'])}"
                    cells.append(f"**{cell}**" if v and v["survives"] else cell)
                out.append(f"| {agent} | " + " | ".join(cells) + " |")
        out += ["", f"Identification of the {plant} rigs ({ID_DURATION:g} s experiments, fitted fields "
                f"{', '.join(ID_FIELDS[plant])} with the torque gain, dead zone and delay; against the rig's true "
                "equivalent model, `identification.oracle`):", "", *identification_lines(data[plant]), ""]  # fmt: skip
    return "\n".join(out) + "\n", data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "rig_ready")
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument("--seeds", type=int, default=SEEDS, help="rigs per reference family")
    parser.add_argument("--smoke", action="store_true", help="one family, 1 s episodes; the page beside the runs")
    add_accept_argument(parser)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    try:
        store = Store(args.runs, args.accept_changed_code)
    except ChangedCodeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    wall = run(store, args.seeds, args.smoke)
    page, data = render(store, wall, args.seeds)
    where = args.runs if args.smoke else args.docs
    where.mkdir(parents=True, exist_ok=True)
    (where / "rig_ready.md").write_text(page)
    (where / "rig_ready.json").write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {where / 'rig_ready.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
