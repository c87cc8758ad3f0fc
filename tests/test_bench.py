"""`datagen bench` runs end to end and writes every figure the issue names (no timing asserted)."""

import json

from gpnet_datagen.datagen.cli import main

KEYS = {
    "views_per_core_second",
    "views_per_core_second_tinyrenderer",
    "speedup_vs_tinyrenderer",
    "epsilon_batch_speedup",
    "scaling_efficiency",
    "worker_peak_rss_mb",
    "driver_peak_rss_mb",
    "bytes_per_view",
    "loader_views_per_second",
    "paper_scale_cpu_hours",
    "phases",
}


def test_bench_quick_writes_every_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--objects", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert KEYS <= set(figures)
    assert set(figures["phases"]) == {
        "prepare",
        "stable_poses",
        "sampling_epsilon",
        "collision_hinge",
        "render",
        "label_projection",
        "validate_write",
    }
    assert abs(sum(p["share"] for p in figures["phases"].values()) - 1.0) < 1e-9
    assert all(figures[k] > 0 for k in KEYS - {"phases"})
    floors = figures["floors_ms_per_view"]
    assert set(floors) == {"render", "compress", "write"} and all(v > 0 for v in floors.values())
    # a floor is the same work done alone: never slower than the phase that contains it
    assert floors["render"] <= figures["phases"]["render"]["ms_per_view"]
    out = capsys.readouterr().out
    assert "speed-up vs TinyRenderer" in out and "x floor" in out
