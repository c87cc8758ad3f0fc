"""Orchestration: the ``datagen`` command line, the Ray driver, the per-object and per-scene
tasks, catalogues and presets, and the audit, report and bench commands. The one folder that
imports every other."""
