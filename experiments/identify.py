"""Identify a rig's model from an experiment on it (``nmpc_gym.identification``) and write it as JSON.

    python scripts/identify.py --env nmpc_gym/TwoLinkArmRig-v0 --seed 3 --duration 30 --out model.json
    python scripts/identify.py --env nmpc_gym/TwoLinkArmRig-v0 --accuracy 5   # identified vs oracle, seeds 0..4

The JSON holds the params (the unit-gain equivalent model ``agents.make(name, env, model_params=...)`` takes; read it
back with ``nmpc_gym.identification.load``), their standard errors, the torque gain, the dead zone, the delay, the
held-out fit, the seed, the env id, the duration and the nmpc_gym version.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym import identification as ident


def accuracy(env_id: str, seeds: Sequence[int], duration: float = 30.0, **options: Any) -> list[dict[str, Any]]:
    """Identified vs oracle on ``env_id``, one row per seed and quantity: {env_id, seed, quantity, identified,
    true, error, std, fit}; ``error`` is relative (identified / true - 1) for the params and the gain, and in
    units of u_max (identified - true fraction) for the dead zone, in seconds for the delay. ``options`` go to
    ``identify`` (e.g. ``method="regressor"``, ``fields=...``)."""
    env = gym.make(env_id)
    rows: list[dict[str, Any]] = []
    try:
        for seed in seeds:
            result = ident.identify(env, seed=int(seed), duration=duration, **options)
            truth = ident.oracle(env, int(seed))
            errors = ident.errors(result, truth)

            def row(
                quantity: str,
                identified: float,
                true: float,
                std: float,
                error: float,
                seed: int = int(seed),
                result: ident.IdentificationResult = result,
            ) -> dict[str, Any]:
                return {
                    "env_id": env_id, "seed": int(seed), "quantity": quantity, "identified": float(identified),
                    "true": float(true), "error": float(error), "abs_error": float(identified) - float(true),
                    "std": float(std), "fit": result.fit,
                    "fit_nominal": result.fit_nominal, "duration": duration, "method": result.method,
                }  # fmt: skip

            for f in result.fields:
                rows.append(row(f, getattr(result.params, f), getattr(truth.params, f), result.std[f], errors[f]))
            rows.append(
                row("torque_gain", result.torque_gain, truth.torque_gain, result.torque_gain_std, errors["torque_gain"])
            )
            for j, v in enumerate(result.dead_zone_fraction):
                tv = truth.dead_zone_fraction[j]
                rows.append(row(f"dead_zone{j + 1}", v, tv, math.nan, v - tv))
            rows.append(row("delay", result.delay, truth.delay, math.nan, result.delay - truth.delay))
    finally:
        env.close()
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """A markdown table of ``accuracy`` rows: per quantity, the error of each seed, the mean |error| and the worst."""
    seeds = sorted({r["seed"] for r in rows})
    quantities = list(dict.fromkeys(r["quantity"] for r in rows))
    head = "| quantity | " + " | ".join(f"seed {s}" for s in seeds) + " | mean abs | worst (seed) |"
    lines = [head, "|" + "---|" * (len(seeds) + 3)]

    def fmt(q: str, e: float) -> str:
        if q == "delay":
            return f"{1e3 * e:+.1f} ms"
        if q.startswith("dead_zone"):
            return f"{100 * e:+.2f} % u_max"
        return f"{100 * e:+.1f} %"

    for q in quantities:
        errs = {r["seed"]: r["error"] for r in rows if r["quantity"] == q}
        worst = max(errs, key=lambda s: abs(errs[s]))
        mean = sum(abs(v) for v in errs.values()) / len(errs)
        cells = " | ".join(fmt(q, errs[s]) if s in errs else "" for s in seeds)
        lines.append(f"| {q} | {cells} | {fmt(q, mean).lstrip('+')} | {fmt(q, errs[worst])} ({worst}) |")
    fits = {r["seed"]: (r["fit"], r["fit_nominal"]) for r in rows}
    cells = " | ".join(f"{fits[s][0]:.3f} ({fits[s][1]:.2f})" for s in seeds)
    lines.append(f"| held-out nRMSE (nominal) | {cells} | | |")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nmpc-gym-identify",
        description="Identify a rig's model from an experiment (positions and commands only) and write it as JSON.",
    )
    p.add_argument("--env", default="nmpc_gym/TwoLinkArmRig-v0", help="env id (the arm or the pendulum, ideal or rig)")
    p.add_argument("--seed", type=int, default=0, help="the seed: the rig drawn and the excitation (default 0)")
    p.add_argument("--duration", type=float, default=30.0, help=f"experiment [s] (>= {ident.MIN_DURATION}, default 30)")
    p.add_argument("--excitation", default="multisine", help=f"one of {list(ident.EXCITATIONS)}")
    p.add_argument("--amplitude", type=float, nargs="+", default=None, help="excitation peak [input units]")
    p.add_argument("--method", default="lsq", help=f"one of {list(ident.METHODS)}")
    p.add_argument("--fields", nargs="+", default=None, help="params fields to fit (default: the plant's)")
    p.add_argument("--out", type=Path, default=None, help="write the result JSON here (default: print it)")
    p.add_argument("--accuracy", type=int, default=None, metavar="N", help="print identified vs oracle, seeds 0..N-1")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    options: dict[str, Any] = {"excitation": args.excitation, "method": args.method, "fields": args.fields}
    if args.amplitude is not None:
        options["amplitude"] = args.amplitude[0] if len(args.amplitude) == 1 else args.amplitude
    try:
        if args.accuracy is not None:
            if args.accuracy < 1:
                raise ValueError(f"--accuracy takes a number of seeds >= 1, got {args.accuracy}")
            rows = accuracy(args.env, range(args.accuracy), args.duration, **options)
            print(f"{args.env}, {args.duration:g} s experiments, identified vs oracle ({args.method}):\n")
            print(table(rows))
            return 0
        env = gym.make(args.env)
        result = ident.identify(env, seed=args.seed, duration=args.duration, **options)
    except (ValueError, gym.error.Error) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = result.to_json()
    if args.out is None:
        print(text)
    else:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
        print(f"wrote {args.out} (held-out nRMSE {result.fit:.3f}; nominal model {result.fit_nominal:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
