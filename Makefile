# Everything runs in a project-local virtual environment (.venv), created on first use from the lock
# (requirements.lock: the exact version of every package, direct and transitive, of every extra below).
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3
EXTRAS := rl,render,plots,nlmpc,tune,ray,dev,docs
LOCK := requirements.lock

.PHONY: setup lock test-latest test-oldest demo lint test test-slow benchmark benchmark-vector train-rl rl-models rl-tuning \
	rl-ablation rl-offnominal rl-budget results yardstick sim-to-real rig-ready docs clean

# Exactly the lock, nothing resolved: pip itself first, then every pinned package without their dependencies
# (the lock holds them all; pip check proves it consistent), then the project, editable, built with the locked
# setuptools (no isolated build environment that would float)
$(VENV)/.installed: pyproject.toml $(LOCK)
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$$(grep '^pip==' $(LOCK))"
	$(PY) -m pip install --quiet --no-deps -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	touch $@

setup: $(VENV)/.installed

# Regenerate the lock from pyproject's ranges: a fresh venv takes the newest versions they allow (torch: the
# pinned CPU build), and its pip freeze is the lock (what was installed and then tested, not a second resolver's
# guess). Run make test afterwards; commit pyproject.toml and requirements.lock together.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --upgrade pip "setuptools>=77"
	.venv-lock/bin/python -m pip install --quiet "torch==2.13.0"
	.venv-lock/bin/python -m pip install --quiet ".[$(EXTRAS)]"
	{ echo "# The locked dev/CI environment of nmpc_gym: what make setup installs, exactly (make lock regenerates it)."; \
	  echo "# extras: $(EXTRAS)"; \
	  echo "# from pyproject.toml's ranges on $$(date -u +%Y-%m-%d), $$(.venv-lock/bin/python -c 'import platform; print("Python", platform.python_version(), platform.machine())')"; \
	  .venv-lock/bin/python -m pip freeze --all --exclude nmpc_gym; } > $(LOCK)
	rm -rf .venv-lock build

# The lower bounds are true (not part of make test): a fresh venv with every lower bound of the runtime and its
# extras pinned (pyproject's ">=" as "=="), then the fast suite; not the lint, whose type check needs numpy >= 2.3's
# stubs, above what the oldest numba allows (pip list of what it took: .venv-oldest/versions.txt)
test-oldest:
	rm -rf .venv-oldest
	$(PYTHON) -m venv .venv-oldest
	.venv-oldest/bin/python -m pip install --quiet --upgrade pip "setuptools>=77" packaging
	.venv-oldest/bin/python -m pip install --quiet "torch==2.13.0"
	.venv-oldest/bin/python -c 'import tomllib; from packaging.requirements import Requirement; \
	    p = tomllib.load(open("pyproject.toml", "rb"))["project"]; \
	    runtime = p["dependencies"] + [r for k, v in p["optional-dependencies"].items() if k not in ("dev", "docs") for r in v]; \
	    print("\n".join(f"{q.name}=={s.version}" for q in map(Requirement, runtime) for s in q.specifier if s.operator == ">="))' \
	    > .venv-oldest/constraints.txt
	.venv-oldest/bin/python -m pip install --quiet -c .venv-oldest/constraints.txt -e ".[rl,render,plots,nlmpc,tune,ray]" \
	    "pytest>=7" "packaging>=23"
	.venv-oldest/bin/python -m pip list --format=freeze > .venv-oldest/versions.txt
	SDL_VIDEODRIVER=dummy .venv-oldest/bin/python -m pytest -q

# Early warning of upstream releases (not part of make test): a fresh venv with the newest versions pyproject's
# ranges allow, then the lint and the fast suite on it; pip list of what it took: .venv-latest/versions.txt
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install --quiet --upgrade pip
	.venv-latest/bin/python -m pip install --quiet "torch==2.13.0"
	.venv-latest/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[$(EXTRAS)]"
	.venv-latest/bin/python -m pip list --format=freeze > .venv-latest/versions.txt
	touch .venv-latest/.installed
	$(MAKE) test VENV=.venv-latest

demo: setup
	$(PY) scripts/evaluate.py --out runs/evaluate

# One formatter, the linter and the type check of the public API ([tool.mypy] in pyproject.toml); part of make test
lint: setup
	$(PY) -m ruff format --check .
	$(PY) -m ruff check .
	$(PY) -m mypy

test: setup lint
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

# Speed and memory against references measured in the same run (docs/benchmark.json; docs/benchmarks.md says
# what each part measures)
benchmark: setup
	$(PY) scripts/benchmark.py --json docs/benchmark.json

# The batched envs and SB3 on them (docs/benchmark_vector.json, docs/ppo_native_vs_dummy.png)
benchmark-vector: setup
	$(PY) scripts/benchmark.py --only envs vector ppo ppo-curves --figure docs/ppo_native_vs_dummy.png \
	    --json docs/benchmark_vector.json

# Train the shipped PPO configuration (agents.rl.SHIPPED["ppo"]: 2M steps on 128 native envs, validated every
# 250k) on each plant, seed 0, into runs/train-rl, one plant after another (docs/results.md's training cost: 290-1189 s
# per plant on one core).
# It writes runs/ only: the shipped models in agents/models are retrained by make rl-models alone.
train-rl: setup
	for env in nmpc_gym/InvertedPendulum-v0 nmpc_gym/VanDerPol-v1 nmpc_gym/TwoLinkArm-v0; do \
	    $(PY) scripts/train_rl.py --env $$env --algo ppo --out runs/train-rl --no-progress || exit 1; \
	done

# Retrain the shipped PPO models (agents/models/ppo*_*.zip, agents/models/seeds): per plant ppo on training
# seeds 0, 1, 2, ppo_residual and ppo_dr (seed 0), 2M steps each on the native batch, two side by side
# (experiments.rl.ship; resumable; docs/results.md records 263-1189 s of one core per model, two side by side)
rl-models: setup
	$(PY) -m experiments.rl.ship --workers 2

# The PPO search as recorded in docs/rl_tuning.db (study ppo_TwoLinkArm-v0) and docs/rl_tuning_ppo.md, repeated into
# runs/ (10 trials of 1.5M steps; the recorded search took 26 min of one core; a rerun adds trials to
# runs/rl_tuning.db's study)
rl-tuning: setup
	mkdir -p runs && $(PY) -m experiments.rl.tuning nmpc_gym/TwoLinkArm-v0 runs/rl_tuning.db 10 1500000 0 ppo 250000

# The ablation of the RL objective's levers (docs/rl_ablation.md: 7 variants x 2 seeds x 1.5M steps, 2 workers; its
# page records 50 min of one core in all, two side by side)
rl-ablation: setup
	$(PY) -m experiments.rl.ablation --workers 2

# The off-nominal levers (docs/rl_offnominal.md: 5 levers on the arm, 3 on the pendulum, x 2 seeds at the shipped 2M
# steps, against the shipped PPO and nMPC on validation episodes; its page records 4.7-10.9 min of one core per
# training; finished trainings and episodes are kept)
rl-offnominal: setup
	$(PY) -m experiments.rl.offnominal --workers 2

# The PPO budget curve (docs/rl_budget.md, .png: 0.5-20M steps x 3 seeds on the arm; its page records 2.1-16.1 min of
# one core per training at 0.5-5M steps, the 10M and 20M trainings not run yet; finished trainings are kept, so it
# resumes across sessions)
rl-budget: setup
	$(PY) -m experiments.rl.budget --workers 2

# Regenerate docs/results.md and docs/results/*.png from the studies in studies/ (its page records 16.1 min on 2 cores)
results: setup
	$(PY) scripts/results.py --workers 2

# Regenerate docs/yardstick.md and docs/frontier.png: the paper's schemes against the full NMPC (nlmpc, rti, gnmpc);
# its page records 77.8 min on 2 cores for 1537 of its 2249 episodes (the others resumed); resumable (rerunning
# continues where an interrupted run stopped)
yardstick: setup
	$(PY) scripts/yardstick.py --workers 2

# docs/sim_to_real.md: pid, pidnmpc, snmpc, nmpc, gnmpc, rti and the three PPO models (experiments.sim_to_real.AGENTS)
# on the ideal env and on the rig (resumable)
sim-to-real: setup
	$(PY) scripts/sim_to_real.py --workers 2

# docs/rig_ready.md: the lab workflow (identify the rig, the rig-ready defaults) on the rig families, per model-based
# agent and PID (one process, its page records 6.7 min; resumable: every episode and identification is stored under
# runs/rig_ready as it finishes)
rig-ready: setup
	$(PY) scripts/rig_ready.py

# The documentation site (mkdocs.yml: docs/ plus the API reference from the docstrings) into site/; warnings are errors
docs: setup
	NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) .venv-latest .venv-oldest .venv-lock runs
