site_name: nmpc_gym
site_description: Nonlinear plants as Gymnasium reference-tracking tasks, the nonlinear MPC schemes of Wilson, Charest & Dubay (2016), full NMPC and an SB3 RL baseline
docs_dir: docs
site_dir: site
strict: true

validation:
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

exclude_docs: |
  gen_*.py
  *.db

nav:
  - Home: index.md
  - Guide:
      - Environments: envs.md
      - Sources of the rig ranges: rig_sources.md
      - Agents: agents.md
      - Full NMPC and gnmpc: nmpc.md
      - RL baselines: rl.md
      - Evaluation and studies: evaluation.md
      - Benchmarks: benchmarks.md
      - Adding your own plant: own_plant.md
      - Sensing wrappers: wrappers.md
      - Reproducibility: reproducibility.md
  - Results:
      - Results: results.md
      - The full-NMPC yardstick: yardstick.md
      - Sim to real: sim_to_real.md
      - The lab workflow on the rig: rig_ready.md
      - Prediction horizons: horizons.md
      - SAC search: rl_tuning.md
      - PPO search: rl_tuning_ppo.md
      - RL ablation: rl_ablation.md
      - RL off-nominal: rl_offnominal.md
      - RL budget curve: rl_budget.md
  - API reference: reference/

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_ref_pages.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/gen_griffe_runtime_docstrings.py:RuntimeDocstrings
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_if_no_docstring: false

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
