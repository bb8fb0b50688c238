site_name: psdse-gym
site_description: A Gymnasium benchmark for power-system dynamic state estimation
repo_url: https://github.com/psdse-gym/psdse-gym
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default

nav:
  - Getting started: index.md
  - The environment contract: env-contract.md
  - Tasks and their physics: tasks.md
  - The SystemModel: system-model.md
  - DSE on the detailed models: detailed.md
  - Writing an estimator: estimators.md
  - Training a learned estimator: training.md
  - Reinforcement learning: rl.md
  - Your own case: cases.md
  - Leaderboard: leaderboard.md
  - Detailed-dynamics leaderboards:
      - Kundur: leaderboard-detailed/kundur/leaderboard.md
      - New England 39-bus: leaderboard-detailed/ne39/leaderboard.md
  - Figures for papers: figures.md
  - API reference:
      - api/index.md
      - Environments: api/envs.md
      - SystemModel and metrics: api/model.md
      - Cases: api/cases.md
      - Grid: api/grid.md
      - Dynamics: api/dynamics.md
      - Measurements: api/measurements.md
      - Wrappers: api/wrappers.md
      - Estimators (baselines): api/baselines.md
      - Learned estimators: api/learned.md
      - Harness: api/harness.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
