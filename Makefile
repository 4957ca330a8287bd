# Everything runs in a project-local virtual environment (.venv), created on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: setup demo lint test test-slow benchmark benchmark-vector train-rl rl-models rl-tuning rl-ablation results \
	yardstick docs clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[rl,render,dev,nlmpc,tune,ray,docs]"
	touch $@

setup: $(VENV)/.installed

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

# The batched envs and SB3 on them (docs/benchmark_vector.json, docs/ppo_native_vs_dummy.png; about 15 min)
benchmark-vector: setup
	$(PY) scripts/benchmark.py --only envs vector ppo ppo-curves --figure docs/ppo_native_vs_dummy.png \
	    --json docs/benchmark_vector.json

# Retrain the shipped SAC models (240k steps, 27-31 min per env on one core; two run side by side). The arm's
# shipped model uses the input-rate training reward and lr 1e-3 (chosen on validation; README, RL baseline).
train-rl: setup
	$(PY) scripts/train_rl.py --env nmpc_gym/InvertedPendulum-v0 --out agents/models --no-progress & \
	$(PY) scripts/train_rl.py --env nmpc_gym/TwoLinkArm-v0 --reward rate --learning-rate 1e-3 --out agents/models \
	    --no-progress; wait
	$(PY) scripts/train_rl.py --env nmpc_gym/VanDerPol-v0 --out agents/models --no-progress

# Retrain the shipped PPO models (agents/models/ppo*_*.zip, agents/models/seeds): per plant ppo on training
# seeds 0, 1, 2, ppo_residual and ppo_dr (seed 0), 2M steps each on the native batch, two side by side
# (experiments.rl.ship; resumable; about 40 min)
rl-models: setup
	$(PY) -m experiments.rl.ship --workers 2

# The PPO search as recorded in docs/rl_tuning.db (study ppo_TwoLinkArm-v0) and docs/rl_tuning_ppo.md, repeated into
# runs/ (10 trials of 1.5M steps, about 30 min on one core; a rerun adds trials to runs/rl_tuning.db's study)
rl-tuning: setup
	mkdir -p runs && $(PY) -m experiments.rl.tuning nmpc_gym/TwoLinkArm-v0 runs/rl_tuning.db 10 1500000 0 ppo 250000

# The ablation of the RL objective's levers (docs/rl_ablation.md: 7 variants x 2 seeds x 1.5M steps, 2 workers; about 30 min)
rl-ablation: setup
	$(PY) -m experiments.rl.ablation --workers 2

# Regenerate docs/results.md and docs/results/*.png from the studies in studies/ (about 25 min on 2 cores)
results: setup
	$(PY) scripts/results.py --workers 2

# Regenerate docs/yardstick.md and docs/frontier.png: the paper's schemes against the full NMPC (nlmpc, rti, gnmpc);
# about 25 min on 2 cores, resumable (rerunning continues where an interrupted run stopped)
yardstick: setup
	$(PY) scripts/yardstick.py --workers 2

# The documentation site (mkdocs.yml: docs/ plus the API reference from the docstrings) into site/; warnings are errors
docs: setup
	NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) runs
