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
  - Guides:
      - Getting started: getting-started.md
      - The layer: layer.md
      - How the layer works: how-it-works.md
      - Your own problem: own-problem.md
      - Your own car: own-plant.md
      - Ecosystem (Gymnasium, Minari, CommonRoad): ecosystem.md
      - Data format: data-format.md
      - Conventions: conventions.md
      - Bad input: bad-input.md
      - Development: development.md
  - Experiments:
      - Experiments and metrics: experiments.md
      - Results: results.md
      - Generalization: generalization.md
      - QP vs NLP: qp-vs-nlp.md
      - Sweeps: sweeps.md
      - Performance: performance.md
  - Notebooks:
      - The layer: notebooks/01_qp_mpc_layer.py
      - D1 static costs: notebooks/02_d1_static_costs.py
      - D2 indirect controller: notebooks/03_d2_indirect_controller.py
      - Baselines: notebooks/04_bco_baseline.py
      - QP vs NLP: notebooks/05_qp_vs_nlp.py
      - Your own problem: notebooks/06_your_own_problem.py
      - Generalization: notebooks/07_generalization.py
  - API reference:
      - lmpcil: api/index.md
      - lmpcil.mpc:
          - lmpcil.mpc: api/mpc/index.md
          - problem: api/mpc/problem.md
          - ops: api/mpc/ops.md
          - linearize: api/mpc/linearize.md
          - native: api/mpc/native.md
          - condense: api/mpc/condense.md
          - qp: api/mpc/qp.md
          - lmpcil.mpc.backends:
              - lmpcil.mpc.backends: api/mpc/backends/index.md
              - base: api/mpc/backends/base.md
              - solvers: api/mpc/backends/solvers.md
              - torch_ipm: api/mpc/backends/torch_ipm.md
          - lmpcil.mpc.diff:
              - lmpcil.mpc.diff: api/mpc/diff/index.md
              - cvxpylayers: api/mpc/diff/cvxpylayers.md
              - osqp_adjoint: api/mpc/diff/osqp_adjoint.md
          - layer: api/mpc/layer.md
          - transcription: api/mpc/transcription.md
          - nlp: api/mpc/nlp.md
          - errors: api/mpc/errors.md
          - checks: api/mpc/checks.md
          - config: api/mpc/config.md
          - kkt: api/mpc/kkt.md
          - polish: api/mpc/polish.md
          - results: api/mpc/results.md
          - validate: api/mpc/validate.md
          - warm_step: api/mpc/warm_step.md
      - lmpcil.problems:
          - lmpcil.problems: api/problems/index.md
          - lane_keeping: api/problems/lane_keeping.md
          - kinematic_car: api/problems/kinematic_car.md
          - feasibility: api/problems/feasibility.md
          - seeded: api/problems/seeded.md
      - lmpcil.road:
          - lmpcil.road: api/road/index.md
          - geometry: api/road/geometry.md
          - track: api/road/track.md
          - tables: api/road/tables.md
          - frenet: api/road/frenet.md
          - schema: api/road/schema.md
          - layouts: api/road/layouts.md
          - plot: api/road/plot.md
          - centerline: api/road/centerline.md
          - commonroad: api/road/commonroad.md
      - lmpcil.vehicle:
          - lmpcil.vehicle: api/vehicle/index.md
          - model: api/vehicle/model.md
          - pacejka: api/vehicle/pacejka.md
          - commonroad: api/vehicle/commonroad.md
          - multibody: api/vehicle/multibody.md
          - plant: api/vehicle/plant.md
          - carfile: api/vehicle/carfile.md
          - identify: api/vehicle/identify.md
          - resolve: api/vehicle/resolve.md
          - steady_state: api/vehicle/steady_state.md
      - lmpcil.human:
          - lmpcil.human: api/human/index.md
          - driver: api/human/driver.md
          - drive: api/human/drive.md
          - generate: api/human/generate.md
          - demos: api/human/demos.md
          - windows: api/human/windows.md
          - minari_io: api/human/minari_io.md
      - lmpcil.learning:
          - lmpcil.learning: api/learning/index.md
          - heads: api/learning/heads.md
          - rollout: api/learning/rollout.md
          - trainer: api/learning/trainer.md
          - bc: api/learning/bc.md
          - simulate: api/learning/simulate.md
          - offline: api/learning/offline.md
      - lmpcil.envs:
          - lmpcil.envs: api/envs/index.md
          - lane_keeping: api/envs/lane_keeping.md
      - lmpcil.studies:
          - lmpcil.studies: api/studies/index.md
          - settings: api/studies/settings.md
          - training: api/studies/training.md
          - evaluation: api/studies/evaluation.md
          - conditions: api/studies/conditions.md
          - ladders: api/studies/ladders.md
          - margin: api/studies/margin.md
          - likeness: api/studies/likeness.md
          - runs: api/studies/runs.md
          - plant_choice: api/studies/plant_choice.md
          - reproduction: api/studies/reproduction.md
          - transfer: api/studies/transfer.md
          - offline: api/studies/offline.md
          - verdicts: api/studies/verdicts.md
          - report: api/studies/report.md
          - compare: api/studies/compare.md
          - lmpcil.studies.bench:
              - lmpcil.studies.bench: api/studies/bench/index.md
              - declared: api/studies/bench/declared.md
              - extras: api/studies/bench/extras.md
              - layers: api/studies/bench/layers.md
              - problem: api/studies/bench/problem.md
              - run: api/studies/bench/run.md
              - summary: api/studies/bench/summary.md
          - sweep: api/studies/sweep.md
          - parallel: api/studies/parallel.md
          - lap: api/studies/lap.md
          - tables: api/studies/tables.md
          - experiments: api/studies/experiments.md
      - lmpcil.paper: api/paper.md
      - lmpcil.interfaces: api/interfaces.md
      - lmpcil.errors: api/errors.md
      - lmpcil.metrics: api/metrics.md
      - lmpcil.plots: api/plots.md
      - lmpcil.cli: api/cli.md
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
  # The notebooks' source is notebooks/NN_name.py (jupytext percent format), executed here at
  # their quick sizes and rendered with their outputs; LMPCIL_DOCS_EXECUTE=false renders the code
  # only (tests/test_docs.py, since tests/test_notebooks.py executes them).
  - mkdocs-jupyter:
      include: ["notebooks/[0-9][0-9]_*.py"]
      execute: !ENV [LMPCIL_DOCS_EXECUTE, true]
      allow_errors: false
      kernel_name: python3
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
