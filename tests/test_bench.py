"""`datagen bench` runs end to end and writes every figure the issue names (no timing asserted)."""

import contextlib
import importlib.util
import io
import json

import pytest

from gpnet_datagen.datagen.bench.bench_scenes import SCENE_PHASES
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
    "loader_views_per_second_in_order",
    "loader_floor_views_per_second",
    "paper_scale_cpu_hours",
    "phases",
}


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> tuple[dict, str]:
    """One quick bench for every test here, one object and one table scene (the units' one
    each, as with the quick bench's two): its figures and what it printed."""
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert (
            main(["bench", "--quick", "--objects", "1", "--scenes", "1", "--json", str(out)]) == 0
        )
    return json.loads(out.read_text()), printed.getvalue()


def test_bench_quick_writes_every_figure(quick):
    figures, out = quick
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
    assert "speed-up vs TinyRenderer" in out and "x floor" in out
    # the two-node loopback scaling: the full bench's (or --cluster's), see the test below
    assert figures["scaling_two_nodes"] is None and "full or --cluster" in out
    # SPEC 11: each phase judged against its floor of the same run, the ratio printed and kept
    targets = figures["phase_targets"]
    assert {k: t["target"] for k, t in targets.items()} == {
        "render": 1.5,
        "label_projection": 0.3,
        "validate_write": 1.5,
    }
    render_ms = figures["phases"]["render"]["ms_per_view"]
    assert targets["label_projection"]["floor_ms"] == pytest.approx(render_ms)
    assert targets["render"]["floor_ms"] == floors["render"]
    for name, t in targets.items():
        ms = figures["phases"][name]["ms_per_view"]
        assert t["ratio"] == pytest.approx(ms / t["floor_ms"]) and t["met"] == (
            t["ratio"] <= t["target"]
        )
        assert f"{t['ratio']:.2f}x" in out and f"<= {t['target']:g}x" in out
    grippers = figures["grippers"]  # SPEC 12: the Panda's hand beside the boxes, same objects
    assert grippers["box"]["views"] == grippers["panda"]["views"] > 0
    assert grippers["panda_x_box"] == pytest.approx(
        grippers["panda"]["views_per_core_second"] / grippers["box"]["views_per_core_second"]
    )
    assert f"panda ({grippers['panda_x_box']:.2f}x)" in out
    scans = figures["scans"]  # the scan-like stratum, quick: three meshes
    assert scans["meshes"] == ["scan-bunny", "scan-cup", "scan-duck"] and scans["views"] > 0
    assert scans["views_per_core_second"] > 0
    assert set(scans["fixed_seconds_per_object"]) == {
        "prepare",
        "stable_poses",
        "sampling_epsilon",
        "collision_hinge",
    }
    assert "scan-like meshes (scan-bunny, scan-cup, scan-duck)" in out
    # their scenes need CoACD's pieces: the full bench's alone
    assert scans["scenes"] is None and "full bench only" in out
    torch_rates = figures["torch_views_per_second_by_workers"]
    if importlib.util.find_spec("torch") is not None:  # the torch extra: 1 and 2 workers (quick)
        assert set(torch_rates) == {"dataloader", "torch_loader"}
        for rates in torch_rates.values():
            assert set(rates) == {"1", "2"} and all(v > 0 for v in rates.values())
    else:
        assert torch_rates == {} and "not installed" in out


def test_bench_quick_writes_the_scene_figures(quick):
    figures, out = quick
    scenes = figures["scenes"]
    assert set(scenes["phases"]) == set(SCENE_PHASES)
    shares = [p["share"] for p in scenes["phases"].values()]
    assert abs(sum(shares) - 1.0) < 1e-9 and all(s > 0 for s in shares)
    assert scenes["scenes"] == 1 and scenes["scenes_failed"] == 0
    assert scenes["views"] == 20 * scenes["scenes"]
    assert 2 <= scenes["objects_per_scene_mean"] <= 6 and scenes["objects_range"] == [2, 6]
    assert scenes["objects_requested_mean"] >= scenes["objects_per_scene_mean"]
    assert 1 <= scenes["objects_annotated"] <= 3  # the quick pool, each object once
    assert scenes["views_per_core_second"] > 0
    # the annotation is counted in the rate: without it the same views cost less
    assert scenes["views_per_core_second_without_annotation"] > scenes["views_per_core_second"]
    assert 0 < scenes["settle_seconds_mean"] <= scenes["settle_seconds_max"]
    assert "scene views per core-second" in out and "settle per scene" in out
    units = figures["scenes_on_units"]
    assert set(units) == {"desk", "shelf"}
    for kind, unit in units.items():
        assert unit["support"] == kind and unit["views"] == 20 * unit["scenes"] > 0
        assert unit["views_per_core_second"] > 0
    assert "x table" in out


def test_the_two_node_scaling_runs_on_loopback_and_leaves_no_process(tmp_path):
    """The bench's two-node path on two tiny objects: one worker on the head (127.0.0.2),
    then one on each node, each with its peak memory; every process of both nodes stopped."""
    import ray

    from conftest import processes_under
    from gpnet_datagen.datagen.bench.bench import two_node_figures, usable
    from gpnet_datagen.datagen.bench.bench_scaling import HEAD_IP, NODE_IP, cluster_scaling
    from gpnet_datagen.schemas.config import RunConfig

    tiny = RunConfig.model_validate(
        {
            "annotation": {"stable_poses": {"max_poses": 1}, "sampling": {"target_grasps": 10}},
            "cameras": {"views_per_pose": 1},
        }
    )
    seen: list[str] = []

    def connect(address: str) -> None:
        seen.append(address)
        ray.init(address=address, log_to_driver=False)
        # both nodes are up, one CPU each
        alive = [n for n in ray.nodes() if n["Alive"]]
        assert sorted(n["NodeManagerAddress"] for n in alive) == [HEAD_IP, NODE_IP]
        assert ray.cluster_resources()["CPU"] == 2

    found = cluster_scaling(usable(2), tiny, tmp_path, connect=connect)
    assert found.one_s > 0 and found.two_s > 0 and found.start_s > 0
    assert set(found.two_workers_mb) == {HEAD_IP, NODE_IP}
    assert found.one_worker_mb > 50 and all(m > 50 for m in found.two_workers_mb.values())
    figures = two_node_figures(found)
    assert figures["efficiency"] == pytest.approx(found.one_s / found.two_s / 2)
    # the stores both runs wrote, every object committed
    from gpnet_datagen.storage.info import store_info

    for workers in (1, 2):
        assert store_info(tmp_path / f"cluster{workers}.zarr")["objects_ok"] == 2 + workers
    (address,) = seen
    assert not ray.is_initialized()
    assert processes_under(f":{address.rsplit(':', 1)[1]} ") == []
