# The checks CI (.ci/run) runs, at each commit, with the tools of the active environment
# (pip install -e ".[test]" -c constraints.txt; then pre-commit install): local hooks of
# language system, so nothing is downloaded at commit time.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (schemas, storage)
        # as .ci/run runs it: mypy sees the repository as the package it installs as
        entry: bash -c 'mkdir -p build/mypy && ln -sfn ../.. build/mypy/gpnet_datagen && MYPYPATH=build/mypy mypy -p gpnet_datagen.schemas -p gpnet_datagen.storage'
        language: system
        files: ^(schemas|storage)/.*\.py$
        pass_filenames: false
