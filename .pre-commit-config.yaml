# `pre-commit install` once (pre-commit is in the dev extra): ruff and mypy on every commit, the
# same versions and settings `make test` uses (the project's own .venv).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/python -m ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy (every package)
        entry: .venv/bin/python -m mypy
        language: system
        types: [python]
        pass_filenames: false
