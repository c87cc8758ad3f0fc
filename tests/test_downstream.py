"""benchmarks/downstream.py end to end in its smallest form: a training store through the
driver, a trained checkpoint, and the trials of random, model and oracle on a held-out object
(no figure is asserted: they are the benchmark's)."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest

pytest.importorskip("torch", reason="needs the optional extra gpnet-datagen[torch]")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "downstream.py"


def test_the_smoke_form_runs_end_to_end_and_writes_its_json(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("downstream", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "downstream.json"
    assert module.main(["--smoke", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["form"] == "smoke" and figures["store"]["views"] > 0
    (point,) = figures["curve"]
    assert point["views"] > 0 and point["steps"] >= 1
    for trials in (point["trials"], figures["random"], figures["oracle"]):
        assert trials["overall"]["trials"] == 2 and sum(trials["outcomes"].values()) == 2
    assert len(figures["held_out"]) == 1  # whole objects: none of them trained on
    assert set(figures["held_out"]).isdisjoint(figures["trained_on"])
    printed = capsys.readouterr().out
    assert "model after" in printed and "oracle" in printed and "random" in printed
