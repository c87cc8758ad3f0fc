"""The settle's rest test (SPEC §9: every object slower than 0.005 m/s and 0.1 rad/s), as the
scene settle asks it, against the test it replaced, on piles of the scan-like meshes.

    python benchmarks/settle_rest_test.py [--piles 6] [--rounds 2] [--json FILE]

The seven scan-like meshes of ``datagen bench`` annotated once, then ``--piles`` piles of six
of them (the paper's scene config, seeded) dropped and settled by
``workers.scenes.scene_settle.pile``, in ``--rounds`` rounds that take each rest test in turn
on the same piles: the baseline asks every body's velocity after each step and tests the
(n, 2, 3) array (``World.velocities`` and ``np.linalg.norm``), the scene settle asks the body
that moved last first and stops at the first still moving. Both must take the same steps and
leave the same poses, to the byte; seconds are this process's CPU time in the piles (the
ratio of the means, and of each test's fastest round, which a shared machine disturbs least). Then,
once more with the scene settle's test, where the steps go: the settles that reach the 2 s cap
(a body never at rest), their share of the steps and CPU, and which object moved at the cap.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from gpnet_datagen.datagen.bench.bench_scans import SCAN_COUNT, scan_meshes
from gpnet_datagen.datagen.bench.bench_scenes import Annotations, arranged
from gpnet_datagen.schemas.config import RunConfig, SceneConfig
from gpnet_datagen.workers.physics.physics import World
from gpnet_datagen.workers.scenes import scene_settle
from gpnet_datagen.workers.scenes.site import site_of


def every_body(world: World, bodies: list[int], config: SceneConfig) -> int:
    """The baseline: every body's speeds as one array after each step; the steps."""
    if not bodies:
        return 0
    limit = int(np.ceil(config.max_settle_seconds / config.time_step))
    for step in range(1, limit + 1):
        world.step()
        speeds = np.linalg.norm(world.velocities(bodies), axis=2)
        if np.all(speeds[:, 0] < config.rest_linear_speed) and np.all(
            speeds[:, 1] < config.rest_angular_speed
        ):
            return step
    return limit


def at_the_cap(objects, config: SceneConfig, site, piles: int, test) -> dict:
    """Where the piles' steps go: the settles that reach ``config.max_settle_seconds`` (some
    body never at rest), their share of the settles' steps and CPU, and the object moving
    fastest (against the rest speeds) at the cap, counted by id."""
    limit = int(np.ceil(config.max_settle_seconds / config.time_step))
    rows: list[tuple[int, float]] = []
    movers: dict[str, int] = {}
    drawn: list = []

    def timed(world: World, bodies: list[int], settle_config: SceneConfig) -> int:
        clock = time.process_time()
        n = test(world, bodies, settle_config)
        rows.append((n, time.process_time() - clock))
        if n >= limit:  # bodies are numbered in the order made: supports, 4 walls, objects
            v = np.linalg.norm(world.velocities(bodies), axis=2)
            k = int(
                np.argmax(v[:, 0] / config.rest_linear_speed + v[:, 1] / config.rest_angular_speed)
            )
            oid = drawn[bodies[k] - len(site.boxes) - 4].object_id
            movers[oid] = movers.get(oid, 0) + 1
        return n

    scene_settle._settle = timed
    try:
        for seed in range(piles):
            rng = np.random.default_rng(seed)
            drawn[:] = [objects[int(i)] for i in rng.integers(len(objects), size=6)]
            scene_settle.pile(list(drawn), config, site, rng)
    finally:
        scene_settle._settle = test
    steps, cpu = np.array(rows).T
    cap = steps >= limit
    return {
        "settles": len(rows),
        "settles_at_cap": int(cap.sum()),
        "steps_share": float(steps[cap].sum() / steps.sum()),
        "cpu_share": float(cpu[cap].sum() / cpu.sum()),
        "fastest_at_cap": dict(sorted(movers.items())),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piles", type=int, default=6, help="piles a round")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of both tests")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    if args.piles < 1 or args.rounds < 1:
        parser.error("--piles and --rounds must be at least 1")
    from gpnet_datagen.datagen.arguments import refuse_unwritable_json

    refuse_unwritable_json(parser, args.json)  # before any measurement
    config = arranged(RunConfig(), "piled")
    with tempfile.TemporaryDirectory(prefix="settle-rest-") as name:
        paths = scan_meshes(Path(name), SCAN_COUNT)
        annotations = Annotations(paths, config, 0)
        annotations.keep_usable()
        objects = [annotations.annotated.scene_object(i) for i in sorted(annotations.paths)]
    site = site_of(config.scenes, 0.0)
    scene_test = scene_settle._settle
    tests = {"every_body": every_body, "scene_settle": scene_test}
    seconds = {k: [] for k in tests}
    steps: dict[str, int] = {}
    poses: dict[str, bytes] = {}
    try:
        for _ in range(args.rounds):
            for label, test in tests.items():
                scene_settle._settle = test
                spent, taken, placed = 0.0, 0, []
                for seed in range(args.piles):
                    rng = np.random.default_rng(seed)
                    drawn = [objects[int(i)] for i in rng.integers(len(objects), size=6)]
                    clock = time.process_time()
                    T, _, _, n = scene_settle.pile(drawn, config.scenes, site, rng)
                    spent += time.process_time() - clock
                    taken += n
                    placed.append(T.tobytes())
                seconds[label].append(spent)
                steps[label], poses[label] = taken, b"".join(placed)
    finally:
        scene_settle._settle = scene_test
    capped = at_the_cap(objects, config.scenes, site, args.piles, scene_test)
    base, new = (float(np.mean(seconds[k])) for k in tests)
    figures = {
        "piles": args.piles,
        "rounds": args.rounds,
        "steps": steps["scene_settle"],
        "same_steps": steps["every_body"] == steps["scene_settle"],
        "same_poses": poses["every_body"] == poses["scene_settle"],
        "cpu_seconds": {k: v for k, v in seconds.items()},
        "us_per_step": {k: 1e6 * float(np.mean(v)) / steps[k] for k, v in seconds.items()},
        "ratio": new / base,
        "ratio_of_fastest_rounds": min(seconds["scene_settle"]) / min(seconds["every_body"]),
        "capped": capped,
        "command": f"python benchmarks/settle_rest_test.py --piles {args.piles} "
        f"--rounds {args.rounds}",
    }
    print(
        f"{args.piles} piles x {args.rounds} rounds, {figures['steps']} steps a round: "
        f"every body {base:.2f} CPU-s, scene settle {new:.2f} ({figures['ratio']:.2f}x, "
        f"fastest rounds {figures['ratio_of_fastest_rounds']:.2f}x); "
        f"same steps {figures['same_steps']}, same poses {figures['same_poses']}; "
        f"{capped['settles_at_cap']} of {capped['settles']} settles reach the cap "
        f"({capped['cpu_share']:.0%} of their CPU), moving there: {capped['fastest_at_cap']}"
    )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
