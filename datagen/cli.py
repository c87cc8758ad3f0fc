"""``datagen``: the command line.

    datagen annotate [--catalogue PATH|GLOB] [--max-objects N] [--seed S] [--config FILE]

``annotate`` runs the per-object geometry (SPEC §1-§5) in this process and prints a summary
per object; mesh errors are reported with their reason and the rest carries on.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from datagen.catalogue import resolve_catalogue
from schemas import AnnotationConfig, MeshError
from workers import annotate_object


def load_config(path: Path | None) -> AnnotationConfig:
    """The config in a YAML or JSON file (defaults for what it leaves out)."""
    if path is None:
        return AnnotationConfig()
    text = path.read_text()
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        data = yaml.safe_load(text) or {}
    else:
        data = json.loads(text)
    return AnnotationConfig.model_validate(data)


def _annotate(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ValidationError as err:
        fields = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in err.errors()
        )
        print(f"datagen: invalid config {args.config}: {fields}", file=sys.stderr)
        return 2
    sources = resolve_catalogue(args.catalogue)[: args.max_objects]
    print(f"{'object':<12}{'poses':>6}{'grasps':>7}{'eps>=0.5':>9}{'positive':>9}{'seconds':>8}")
    failures = 0
    for source in sources:
        start = time.perf_counter()
        try:
            record = annotate_object(source, config, args.seed)
        except MeshError as err:
            failures += 1
            print(f"{source.stem:<12} rejected: {err.reason}: {err.message}")
            continue
        good = (record.grasps.epsilon >= config.force_closure.quality_threshold).mean()
        print(
            f"{record.object_id:<12}{len(record.stable_poses):>6}{len(record.grasps):>7}"
            f"{good:>9.0%}{record.hinge.positive.mean():>9.0%}"
            f"{time.perf_counter() - start:>8.2f}"
        )
    print(f"{len(sources) - failures} annotated, {failures} rejected")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="datagen", description="GP-net training data.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every stage")
    commands = parser.add_subparsers(dest="command", required=True)
    annotate = commands.add_parser("annotate", help="annotate objects and print a summary")
    annotate.add_argument("--catalogue", help="mesh file, folder or glob (default: embedded)")
    annotate.add_argument("--max-objects", type=int, default=8)
    annotate.add_argument("--seed", type=int, default=0)
    annotate.add_argument("--config", type=Path, help="YAML or JSON run configuration")
    annotate.set_defaults(run=_annotate)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING)
    return args.run(args)


if __name__ == "__main__":
    raise SystemExit(main())
