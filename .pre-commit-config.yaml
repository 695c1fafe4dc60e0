# pre-commit install  (then every commit runs these; `pre-commit run --all-files` runs them now)
# The hooks use the project's own environment (`pip install -e ".[dev]"`), so the versions are
# the ones pyproject.toml pins and no hook repository is downloaded.
repos:
  - repo: local
    hooks:
      - id: ruff-lint
        name: ruff (lint)
        entry: ruff check --fix
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff (format)
        entry: ruff format
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (src/lmpcil, settings in pyproject.toml)
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
