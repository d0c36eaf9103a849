# `pre-commit install` once (pre-commit is not a project dependency): the checks scripts/test.sh runs first,
# with the project's own pinned tools from .venv (scripts/bootstrap.sh dev).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: lint-imports
        name: import contracts
        entry: .venv/bin/lint-imports
        language: system
        pass_filenames: false
        types: [python]
