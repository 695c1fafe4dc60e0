site_name: lmpcil
site_description: MPC-based imitation learning for safe, human-like driving
docs_dir: docs
strict: true
theme:
  name: material
  font: false            # no web fonts: the site builds and reads offline
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The layer: layer.md
  - How the layer works: how-it-works.md
  - Your own problem: own-problem.md
  - Ecosystem (Gymnasium, Minari, CommonRoad): api/envs.md
  - Data format: data-format.md
  - Experiments and metrics: experiments.md
  - Results: results.md
  - Generalization: generalization.md
  - QP vs NLP: qp-vs-nlp.md
  - Sweeps: sweeps.md
  - Performance: performance.md
  - Conventions: conventions.md
  - Bad input: bad-input.md
  - Development: development.md
  - Notebooks:
      - The layer: notebooks/01_qp_mpc_layer.ipynb
      - D1 static costs: notebooks/02_d1_static_costs.ipynb
      - D2 indirect controller: notebooks/03_d2_indirect_controller.ipynb
      - Baselines: notebooks/04_bco_baseline.ipynb
      - QP vs NLP: notebooks/05_qp_vs_nlp.ipynb
      - Your own problem: notebooks/06_your_own_problem.ipynb
      - Generalization: notebooks/07_generalization.ipynb
  - API reference:
      - lmpcil.mpc (the generic layer): api/mpc.md
      - lmpcil.problems: api/problems.md
      - lmpcil.paper: api/paper.md
      - lmpcil.road: api/road.md
      - lmpcil.vehicle: api/vehicle.md
      - lmpcil.human: api/human.md
      - lmpcil.learning and lmpcil.metrics: api/learning.md
      - lmpcil.studies: api/studies.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/griffe_sphinx_roles.py:SphinxRoles
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            filters: ["!^_"]
