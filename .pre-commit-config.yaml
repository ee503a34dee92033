# Local hooks only: nothing is downloaded. They use the project's own tools in .venv (`make venv` puts them
# there), so the versions are those of settings.ini's dev requirements. Enable with `.venv/bin/pre-commit install`.
repos:
  - repo: local
    hooks:
      - id: nbdev-clean
        name: nbdev_clean (strip notebook metadata and execution counts)
        entry: .venv/bin/nbdev_clean
        language: system
        files: \.ipynb$
        pass_filenames: false
      - id: ruff
        name: ruff check (unused names, semicolons, long lines; config in pyproject.toml)
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, jupyter]
