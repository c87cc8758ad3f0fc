"""``datagen bench`` (also ``benchmarks/run.py``): the whole service measured on this machine,
every figure beside its baseline from the same run.

    datagen bench [--quick] [--cluster] [--objects N] [--scenes N] [--json FILE]

The figures come from :mod:`datagen.bench.bench_pipeline` (one object's stages and their floors),
:mod:`datagen.bench.bench_scaling` (Ray workers), :mod:`datagen.bench.bench_loader` (reading) and
:mod:`datagen.bench.bench_scenes` (arranged scenes, SPEC §9).
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from gpnet_datagen.datagen.arguments import bench_arguments
from gpnet_datagen.datagen.bench.bench_loader import loader_rates, torch_rates
from gpnet_datagen.datagen.bench.bench_pipeline import (
    PAPER_VIEWS,
    Floors,
    end_to_end,
    epsilon_speedup,
)
from gpnet_datagen.datagen.bench.bench_scaling import ClusterScaling, cluster_scaling, scaling
from gpnet_datagen.datagen.bench.bench_scans import SCAN_COUNT, scan_meshes
from gpnet_datagen.datagen.bench.bench_scenes import (
    Annotations,
    arranged,
    print_scenes,
    print_units,
    scan_scene_bench,
    scene_bench,
)
from gpnet_datagen.datagen.catalogue import default_catalogue
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.tinyrenderer import TinyRenderer
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.storage.info import store_info, task_keys
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh


def usable(count: int, skip: int = 0) -> list[Path]:
    """The first ``count`` default-catalogue objects whose mesh prepares."""
    from gpnet_datagen.schemas import MeshConfig

    out = []
    for path in sorted(default_catalogue().glob("*/*.urdf"))[skip:]:
        try:
            prepare_mesh(load_source(path, "x"), MeshConfig(), np.random.default_rng(0))
        except MeshError:
            continue
        out.append(path)
        if len(out) == count:
            break
    return out


def main(argv: list[str] | None = None) -> int:
    args = bench_arguments(argv)  # a bad one is refused before anything is measured
    if isinstance(args, int):
        return args
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    n = args.objects or (3 if args.quick else 10)
    paper = RunConfig()
    if args.quick:  # fewer poses per object, the paper's numbers otherwise
        paper = RunConfig.model_validate({"annotation": {"stable_poses": {"max_poses": 4}}})
    mini = RunConfig.model_validate(
        {
            "annotation": {"stable_poses": {"max_poses": 2}, "sampling": {"target_grasps": 50}},
            "cameras": {"views_per_pose": 5},
        }
    )
    paths = usable(n)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0, driver_rss = time.perf_counter(), 0.0
        # 24 objects: a run of 12 took about 2 s on 2 workers, decided by whichever object
        # came last (the efficiency measured the tail, not the throughput)
        scaled_paths = usable(6 if args.quick else 24, skip=n)
        scaled = scaling(scaled_paths, mini, folder, paths[:2], paper)
        one, two, worker_rss = scaled.one_s, scaled.two_s, scaled.paper_peak_mb
        # the same objects on two nodes of this machine's loopback (about 20 s to start them)
        nodes = None
        if args.cluster or not args.quick:
            nodes = cluster_scaling(scaled_paths, mini, folder)
        driver_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        floor_run = Floors(folder)
        views, cpu, phases, url = end_to_end(
            paths, paper, RayCastRenderer(), folder, "fast", floor_run
        )
        with TinyRenderer(paper.render.near, paper.render.far) as tiny:
            tiny_paths = paths[: max(1, n // 3)]
            tiny_views, tiny_cpu, _, _ = end_to_end(tiny_paths, paper, tiny, folder, "tiny")
        batched, looped, eps_speedup = epsilon_speedup(paths[0], paper)
        floor = floor_run.ms_per_view()
        store_floor = floor_run.store_ms_per_view() | floor_run.sizes
        # the floor of before, the images only, kept as a second figure
        image_floor = max(floor["compress"] + floor["write"], 1e-9)
        image_ratio = 1e3 * phases["validate_write"] / views / image_floor
        info = store_info(url)
        keys = task_keys(url)
        loader = loader_rates(url, 200 if args.quick else 500)
        torch_figures = torch_rates(url, *((200, (1, 2)) if args.quick else (600, (1, 2, 4))))
        pool = paths if n >= 3 else usable(3)  # the objects the scenes draw from
        count = args.scenes or (2 if args.quick else 10)
        annotations = Annotations(pool, arranged(paper), 0)
        scenes = scene_bench(pool, paper, folder, count, objects=annotations)
        scene_keys = task_keys(folder / "scenes-table.zarr").get("scene", {})
        # scenes on furniture units (SPEC §10) of the same objects, against the table's
        units = {
            kind: scene_bench(
                pool, paper, folder, max(1, count // 2), support=kind, objects=annotations
            )
            for kind in ("desk", "shelf")
        }
        # the scan-like stratum: dense concave meshes through the same stages (SPEC §11)
        scan_paths = scan_meshes(folder, 3 if args.quick else SCAN_COUNT)
        scan_views, scan_cpu, scan_phases, _ = end_to_end(
            scan_paths, paper, RayCastRenderer(), folder, "scans"
        )
        # and their scenes, arranged and piled, on hulls the contacts prove and exact pieces
        # (CoACD, 5-40 s an object on these cores, no cache) only where they do not (SPEC
        # §11a): the full bench only, so that the quick one keeps to CI's time
        scan_scenes = None
        if not args.quick:
            scan_scenes = scan_scene_bench(scan_paths, paper, folder, max(1, count // 2))
        # the Panda's hand from its URDF (SPEC §12) against the box model, same objects
        grippers = gripper_bench(paths[: max(1, n // 3)], paper, folder)
        elapsed = time.perf_counter() - t0
    rate, tiny_rate = views / cpu, tiny_views / tiny_cpu
    total = sum(phases.values())
    figures = {
        "views_per_core_second": rate,
        "views_per_core_second_tinyrenderer": tiny_rate,
        "speedup_vs_tinyrenderer": rate / tiny_rate,
        "epsilon_batch_speedup": eps_speedup,
        "scaling_efficiency": scaled.efficiency,
        "scaling_seconds": {"one_worker_one_cpu": one, "two_workers_one_cpu_each": two},
        "scaling_pinned_to_cores": scaled.pinned,
        "scaling_two_nodes": None if nodes is None else two_node_figures(nodes),
        "scaling_worker_peak_rss_mb": {
            "one_worker": scaled.one_worker_mb,
            "two_workers": list(scaled.two_workers_mb),
        },
        "worker_peak_rss_mb": worker_rss,
        "driver_peak_rss_mb": driver_rss,
        "bytes_per_view": info["bytes_per_view"],
        "keys_per_object": keys["object"]["keys_mean"],
        "keys_per_scene": scene_keys.get("keys_mean", 0.0),
        "loader_views_per_second": loader["random"],
        "loader_views_per_second_in_order": loader["in_order"],
        "loader_floor_views_per_second": loader["floor"],
        "torch_views_per_second_by_workers": torch_figures,
        "paper_scale_cpu_hours": PAPER_VIEWS / rate / 3600,
        "phases": {
            k: {
                "seconds": v,
                "share": v / total,
                "ms_per_view": 1e3 * v / views,
                "seconds_per_object": v / len(paths),
            }
            for k, v in phases.items()
        },
        "floors_ms_per_view": floor,
        "store_floor_ms_per_view": store_floor,
        "phase_targets": phase_targets(phases, views, floor, store_floor),
        "validate_write_x_image_floor": image_ratio,
        "scans": {
            "meshes": [p.stem for p in scan_paths],
            "views": scan_views,
            "views_per_core_second": scan_views / scan_cpu,
            "x_default": (scan_views / scan_cpu) / rate,
            "fixed_seconds_per_object": {k: scan_phases[k] / len(scan_paths) for k in FIXED_PHASES},
            "scenes": scan_scenes,
        },
        "grippers": grippers,
        "scenes": scenes,
        "scenes_on_units": units,
        "objects": len(paths),
        "views": views,
        "quick": args.quick,
        "seconds": elapsed,
    }
    _print(figures, batched, looped, one, two, len(paths), len(tiny_paths))
    _print_scans(figures["scans"])
    _print_grippers(grippers)
    print_scenes(scenes, figures)
    print_units(units, scenes)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


def two_node_figures(nodes: ClusterScaling) -> dict:
    """The two-node loopback cluster's scaling figures, as the JSON holds them."""
    return {
        "efficiency": nodes.efficiency,
        "seconds": {"one_worker_one_cpu": nodes.one_s, "two_workers_one_cpu_each": nodes.two_s},
        "worker_peak_rss_mb": {
            "one_worker": nodes.one_worker_mb,
            "two_workers_by_node": nodes.two_workers_mb,
        },
        "pinned_to_cores": nodes.pinned,
        "nodes_start_seconds": nodes.start_s,
    }


# the per-object phases (the rest are per view): the fixed cost of an object
FIXED_PHASES = ("prepare", "stable_poses", "sampling_epsilon", "collision_hinge")


def gripper_bench(paths: list[Path], config: RunConfig, folder: Path) -> dict:
    """Labelled views per core-second and the hinge's seconds per object with the box model
    and with the Panda's hand (SPEC §12), the same objects and config otherwise."""
    from gpnet_datagen.datagen.driver import resolve_run_gripper

    data = config.model_dump()
    data["annotation"]["gripper"] = "panda"
    panda, _ = resolve_run_gripper(RunConfig.model_validate({**data, "storage": config.storage}))
    out = {}
    for name, run_config in (("box", config), ("panda", panda)):
        views, cpu, phases, _ = end_to_end(paths, run_config, RayCastRenderer(), folder, name)
        out[name] = {
            "views": views,
            "views_per_core_second": views / cpu,
            "collision_hinge_seconds_per_object": phases["collision_hinge"] / len(paths),
        }
    out["panda_x_box"] = out["panda"]["views_per_core_second"] / out["box"]["views_per_core_second"]
    return out


def _print_grippers(grippers: dict) -> None:
    """The hand from a robot description beside the box model."""
    box, panda = grippers["box"], grippers["panda"]
    print(
        f"\ngrippers, the same objects ({box['views']} views with the boxes)\n"
        f"{'labelled views per core-second':<36}{box['views_per_core_second']:>10.1f} box"
        f"{panda['views_per_core_second']:>10.1f} panda ({grippers['panda_x_box']:.2f}x)\n"
        f"{'hinge collisions per object':<36}{box['collision_hinge_seconds_per_object']:>8.2f} s"
        f" box{panda['collision_hinge_seconds_per_object']:>8.2f} s panda"
    )


def _print_scans(scans: dict) -> None:
    """The scan-like stratum beside the default catalogue's figures."""
    fixed = scans["fixed_seconds_per_object"]
    split = ", ".join(f"{k} {v:.2f}" for k, v in fixed.items())
    print(
        f"\nscan-like meshes ({', '.join(scans['meshes'])}), {scans['views']} views\n"
        f"{'labelled views per core-second':<36}{scans['views_per_core_second']:>20.1f}   "
        f">= 60 ({scans['x_default']:.2f}x the default catalogue's)\n"
        f"{'fixed cost per object':<36}{sum(fixed.values()):>18.2f} s   <= 2 s ({split})"
    )
    scenes = scans["scenes"]
    if scenes is None:
        print(f"{'scene views per core-second':<36}{'full bench only':>20}   >= 25")
        return
    annotate = scenes["annotate_seconds_per_object"]
    print(
        f"{'scene views per core-second':<36}{scenes['views_per_core_second']:>20.1f}   >= 25 "
        f"({scenes['scenes']} scenes, {scenes['views']} views; annotation counted, "
        f"{annotate:.1f} CPU-s an object; pieces made cold where needed)\n"
        f"{'  without annotation':<36}{scenes['views_per_core_second_without_annotation']:>20.1f}\n"
        f"{'  objects on their pieces':<36}{scenes['pieces_share']:>20.1%}   "
        f"({scenes['bodies']}; worst contact {scenes['contact_error_max_mm']:.2f} mm)"
    )
    for oid, reason in scenes["refused"].items():
        print(f"  not in scenes: {oid} ({reason})")


# SPEC §11: each phase against its floor in the same run (label projection against render)
PHASE_TARGETS = {"render": 1.5, "label_projection": 0.3, "validate_write": 1.5}


def phase_targets(
    phases: dict[str, float], views: int, floor: dict[str, float], store_floor: dict[str, float]
) -> dict:
    """Per phase of :data:`PHASE_TARGETS`: its floor (ms per view: embree alone on the same
    rays for render, the render itself for label projection, compression alone plus the write
    of its bytes for validate + write: the store floor, blosc on every chunk the phase stores
    and the write of every file, :meth:`Floors.measure_store`), its ratio to it, the target
    and whether it is met."""
    render = 1e3 * phases["render"] / views
    floors = {
        "render": floor["render"],
        "label_projection": render,
        "validate_write": store_floor["compress"] + store_floor["write"],
    }
    out = {}
    for name, target in PHASE_TARGETS.items():
        ratio = 1e3 * phases[name] / views / max(floors[name], 1e-9)
        out[name] = {
            "floor_ms": floors[name],
            "ratio": ratio,
            "target": target,
            "met": ratio <= target,
        }
    return out


def _two_node_rows(nodes: dict | None) -> list[tuple[str, str, str]]:
    """The table's rows of the two-node loopback scaling (one saying how to get it where the
    run did not measure it)."""
    if nodes is None:
        return [("  same on 2 loopback nodes", "full or --cluster", "")]
    seconds, rss = nodes["seconds"], nodes["worker_peak_rss_mb"]
    peaks = [rss["one_worker"], *rss["two_workers_by_node"].values()]
    return [
        (
            "  same on 2 loopback nodes",
            f"{nodes['efficiency']:.2f}",
            f">= 0.9 ({seconds['one_worker_one_cpu']:.1f} s vs "
            f"{seconds['two_workers_one_cpu_each']:.1f} s; nodes up in "
            f"{nodes['nodes_start_seconds']:.0f} s, not counted)",
        ),
        (
            "  their peak RSS",
            " / ".join(f"{m:.0f}" for m in peaks) + " MB",
            "1 worker / 2 workers (" + ", ".join(rss["two_workers_by_node"]) + ")",
        ),
    ]


def _print(f: dict, batched: float, looped: float, one: float, two: float, n: int, nt: int) -> None:
    torch_rates = f["torch_views_per_second_by_workers"]
    torch_lines = {
        name: " / ".join(f"{v:.0f}" for v in rates.values()) + " views/s"
        for name, rates in torch_rates.items()
    } or dict.fromkeys(("dataloader", "torch_loader"), "not installed")
    counts = "/".join(str(k) for k in next(iter(torch_rates.values()), {1: 0, 2: 0, 4: 0}))
    rows = [
        ("labelled views per core-second", f"{f['views_per_core_second']:.1f}", ">= 100"),
        ("  same with TinyRenderer", f"{f['views_per_core_second_tinyrenderer']:.1f}", "baseline"),
        ("  speed-up vs TinyRenderer", f"{f['speedup_vs_tinyrenderer']:.2f}x", ">= 6x"),
        (
            "epsilon: batch vs per-grasp loop",
            f"{f['epsilon_batch_speedup']:.1f}x",
            f"{batched * 1e3:.0f} vs {looped * 1e3:.0f} ms",
        ),
        (
            "scaling 1 -> 2 workers, 1 CPU each",
            f"{f['scaling_efficiency']:.2f}",
            f">= 0.9 ({one:.1f} s vs {two:.1f} s)",
        ),
        (
            "  their peak RSS",
            " / ".join(
                f"{m:.0f}"
                for m in [
                    f["scaling_worker_peak_rss_mb"]["one_worker"],
                    *f["scaling_worker_peak_rss_mb"]["two_workers"],
                ]
            )
            + " MB",
            "1 worker / 2 workers",
        ),
        *_two_node_rows(f["scaling_two_nodes"]),
        ("worker peak RSS", f"{f['worker_peak_rss_mb']:.0f} MB", "<= 400 MB"),
        ("driver peak RSS", f"{f['driver_peak_rss_mb']:.0f} MB", ""),
        ("bytes per view", f"{f['bytes_per_view'] / 1e3:.1f} kB", "<= 250 kB"),
        (
            "keys per object / clutter scene",
            f"{f['keys_per_object']:.0f} / {f['keys_per_scene']:.0f}",
            "<= 13 / 10 (schema 5: 15 / 12)",
        ),
        (
            "loader, dense targets, random",
            f"{f['loader_views_per_second']:.0f} views/s",
            f">= 500 (floor {f['loader_floor_views_per_second']:.0f}: the same decoding alone)",
        ),
        ("  same, in store order", f"{f['loader_views_per_second_in_order']:.0f} views/s", ""),
        (
            f"DataLoader(torch_views), {counts} w.",
            torch_lines["dataloader"],
            f"{os.cpu_count()} cores; workers send dense maps",
        ),
        (f"torch_loader, {counts} workers", torch_lines["torch_loader"], "the same batches"),
        ("paper scale (260,340 views)", f"{f['paper_scale_cpu_hours']:.2f} CPU-hours", "<= 0.75"),
    ]
    print(
        f"{n} objects, {f['views']} views end to end (TinyRenderer on {nt}); "
        f"{f['seconds']:.0f} s in all"
    )
    for name, value, target in rows:
        print(f"{name:<36}{value:>20}   {target}")
    print(
        f"\n{'phase':<20}{'share':>8}{'ms/view':>10}{'s/object':>10}{'floor ms':>10}"
        f"{'x floor':>9}{'target':>9}"
    )
    for name, p in f["phases"].items():
        line = (
            f"{name:<20}{p['share']:>8.1%}{p['ms_per_view']:>10.2f}{p['seconds_per_object']:>10.3f}"
        )
        target = f["phase_targets"].get(name)
        if target is not None:
            line += f"{target['floor_ms']:>10.2f}{target['ratio']:>8.2f}x"
            line += f"{'<= ' + format(target['target'], 'g') + 'x':>9}"
        print(line)
    image = f["floors_ms_per_view"]["compress"] + f["floors_ms_per_view"]["write"]
    print(f"{'  images-only floor':<48}{image:>10.2f}{f['validate_write_x_image_floor']:>8.2f}x")
    floor, store = f["floors_ms_per_view"], f["store_floor_ms_per_view"]
    print(
        "floors, same run: render = embree alone on the renderer's rays; validate_write = "
        f"blosc alone on every chunk it stores ({store['compress']:.2f} ms) + writing every "
        f"file it stores ({store['write']:.2f} ms; {store['floor_files']} files, "
        f"{store['floor_bytes']} bytes, the store {store['store_files']} and "
        f"{store['store_bytes']}); the images-only floor of before = blosc on the images "
        f"({floor['compress']:.2f} ms) + writing their bytes ({floor['write']:.2f} ms)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
