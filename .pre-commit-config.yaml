# The same checks as CI (.ci/run), on the whole tree, on every commit: `pre-commit install`
# once. Each hook runs exactly CI's command.
# They run in the project's own environment (language: system), so the ruff and mypy
# versions and the mypy configuration are exactly those `pip install -e ".[test]"` gives.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check .
        language: system
        pass_filenames: false
        always_run: true
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check .
        language: system
        pass_filenames: false
        always_run: true
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        pass_filenames: false
        always_run: true
