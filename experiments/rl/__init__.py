"""Experiments on the RL baseline: shipping models, the search, the ablation and the across-seed report."""
