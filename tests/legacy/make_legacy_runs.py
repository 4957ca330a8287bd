"""Writes the run directories in tests/legacy/ with the code of commit f5a86fe, before issue 28's vocabulary
(the latency as a string "0" / "fixed:T" / "measured", the variants under "agents" in run.json, study.toml
with ``latency = "0"``); tests/test_vocabulary.py reopens and resumes them with today's code.

    git archive f5a86fe | tar -x -C /tmp/oldcode
    PYTHONPATH=/tmp/oldcode python tests/legacy/make_legacy_runs.py tests/legacy

Small on purpose: Van der Pol, step_fixed, 0.1 s episodes.
"""

import sys
from pathlib import Path

import agents
from experiments.cli import Execution, run_study
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.study import Study, Sweep

VDP = "nmpc_gym/VanDerPol-v1"


def flaky_factory(name, env, model_params=None, **options):
    """agents.make, except that "zero" agents fail on seed 1 in the middle of the episode (a failed row)."""
    agent = agents.make(name, env, model_params=model_params, **options)
    if name == "zero":
        real = agent.act

        def act(obs):
            if env.unwrapped.np_random_seed == 1 and env.unwrapped._k == 5:
                raise RuntimeError("boom")
            return real(obs)

        agent.act = act
    return agent


def main(out: Path) -> None:
    variants = (
        Variant("pid"),
        Variant("pid", latency="fixed:0.01"),
        Variant("pid", latency="measured"),
        Variant("zero"),
    )
    config = EvalConfig(
        envs=(VDP,), references=("step_fixed",), seeds=(0, 1), agents=variants, duration=0.1, latency="0"
    )
    evaluate(config, out / "evaluate", flaky_factory)
    study = Study(
        envs=(VDP,),
        agents=("pid",),
        references=("step_fixed",),
        seeds=(0,),
        sweeps=(Sweep("latency", (0.0, 0.01)),),
        duration=0.1,
    )
    assert run_study(study, Execution(out=out / "sweep", workers=1, no_figures=True)) == 0


if __name__ == "__main__":
    main(Path(sys.argv[1]))
