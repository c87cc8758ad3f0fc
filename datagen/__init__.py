"""Orchestration: the command line (and, later, the Ray driver and the per-object task)."""
