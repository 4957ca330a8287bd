"""The experiments layer: the composition of envs, agents and the evaluation core into runs and pages.

- ``cli``: the evaluate, sweep and train commands (``scripts/evaluate.py``, ``sweep.py``, ``train_rl.py``;
  the ``nmpc-gym-*`` console scripts);
- ``results``, ``yardstick``, ``horizons``: the generated pages of docs/ (``make results``, ``make yardstick``);
- ``benchmark``: speed and memory benchmarks (``make benchmark``);
- ``rl``: the shipped RL models (``ship``), the hyperparameter search (``tuning``), the ablation of the
  training objective (``ablation``) and the across-seed statistics and learning curves (``report``).

It imports ``agents`` and ``nmpc_gym``; nothing imports it (``scripts/`` are shims of a few lines). Only this
layer prints, shows progress bars or writes pages.
"""
