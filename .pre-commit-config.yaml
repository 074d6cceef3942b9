# The same checks as CI (.ci/run), run on every commit: `pre-commit install` once.
# They run in the project's own environment (language: system), so the ruff and mypy
# versions and the mypy configuration are exactly those `pip install -e ".[test]"` gives.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        pass_filenames: false
        types_or: [python, pyi]
