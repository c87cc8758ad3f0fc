"""Simulated grasp trials (SPEC §13) of the oracle, the labels and the random floor, on the
default catalogue and on scan-like meshes, with 2 workers; prints the rates, the outcomes and
the cost, and writes JSON.

    python benchmarks/trials.py [--objects 8] [--trials 20] [--workers 2] [--json FILE]
        [--gripper box|panda] [--quick]

The oracle's rate is the first measure of the labels that is not a proxy: do the positives the
generator writes lift the object in the paper's protocol? ``labels`` executes collision-free
rows drawn evenly across ε and reports success per ε decile (the calibration of ε). No figure
here is a test's pass condition.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from gpnet_datagen.datagen.bench import usable
from gpnet_datagen.datagen.bench_scans import scan_meshes
from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
from gpnet_datagen.datagen.driver import resolve_run_gripper
from gpnet_datagen.datagen.evaluate import evaluate, format_report
from gpnet_datagen.datagen.trial import Protocol
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.evaluate import TrialConfig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8, help="default-catalogue objects")
    parser.add_argument(
        "--scans",
        default="cup,duck,sphere,plate",
        help="scan-like meshes by name (bunny and teddy take minutes of CoACD each)",
    )
    parser.add_argument("--trials", type=int, default=20, help="trials per object")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--gripper", default="box", help="box, panda or pr2")
    parser.add_argument("--policies", default="oracle,labels,random")
    parser.add_argument("--quick", action="store_true", help="2 objects, 2 scans, 5 trials")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if args.quick:
        args.objects, args.scans, args.trials = 2, "cup,duck", 5
    config = RunConfig.model_validate({"annotation": {"gripper": args.gripper}})
    config, hand_files = resolve_run_gripper(config)
    figures: dict = {"gripper": args.gripper, "trials_per_object": args.trials, "strata": {}}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {
            "default": usable(args.objects),
            "scans": [
                p
                for p in scan_meshes(Path(tmp), 6)
                if p.stem.removeprefix("scan-") in args.scans.split(",")
            ],
        }
        for stratum, files in paths.items():
            entries = [e for p in files for e in resolve_catalogue(str(p)).entries]
            ids = object_ids(entries)
            for policy in args.policies.split(","):
                trials = TrialConfig(trials=args.trials)
                started = time.perf_counter()
                protocol = Protocol(config, policy, trials, 0, hand_files)
                report, _ = evaluate(entries, ids, protocol, args.workers)
                wall = time.perf_counter() - started
                print(f"\n== {stratum}: {len(ids)} objects ==\n{format_report(report)}")
                print(f"wall seconds {wall:.0f} on {args.workers} workers (annotation included)")
                figures["strata"].setdefault(stratum, {})[policy] = {
                    "overall": report.overall.model_dump(),
                    "outcomes": report.outcomes,
                    "per_decile": [d.model_dump() for d in report.per_decile],
                    "seconds_per_trial": report.seconds_per_trial,
                    "trials_per_core_second": report.trials_per_core_second,
                    "wall_seconds": wall,
                    "failures": report.failures,
                }
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
