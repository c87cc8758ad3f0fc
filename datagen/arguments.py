"""The argument checks every command shares, made before any work: a bad argument is said
in one line (exit status 2) before a trial, a measurement, Ray or the geometry stack starts.

Each command declares its options' kinds in :data:`RULES`: counts that must be at least 1,
values that must be positive, the files, folders and stores it writes, and the options that
mean something only where it composes scenes. :func:`check_arguments` applies them to a
parsed namespace (values given as keywords stand in for the namespace's, for what a config
file decided). Only the standard library is imported here.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Rules:
    """What a command's options must be; each item names an option by its ``dest``."""

    not_negative: tuple[str, ...] = ("seed",)  # seeds and amounts: None (unset) or >= 0
    at_least_one: tuple[str, ...] = ()  # counts: None (unset) or >= 1
    positive: tuple[str, ...] = ()  # durations: > 0
    files: tuple[str, ...] = ()  # a file it writes (through a temporary file and a rename)
    folders: tuple[str, ...] = ()  # a folder it writes files into (made if missing)
    stores: tuple[str, ...] = ()  # a store it writes (a folder of folders, made if missing)
    scene_options: tuple[str, ...] = ()  # options that mean something only with scenes


RULES: dict[str, Rules] = {
    "run": Rules(
        at_least_one=("max_objects", "num_cpus"),
        positive=("lease_timeout",),
        stores=("output", "collision_cache"),
        scene_options=("scene_mode", "support"),
    ),
    "annotate": Rules(at_least_one=("max_objects",), stores=("output",)),
    "audit": Rules(at_least_one=("sample", "workers"), files=("out",), stores=("collision_cache",)),
    "report": Rules(at_least_one=("views",), folders=("out",)),
    "evaluate": Rules(
        at_least_one=("max_objects", "trials", "workers", "scenes"),
        files=("json",),
        folders=("out",),
        scene_options=("scene_mode", "support"),
    ),
    "bench": Rules(not_negative=(), at_least_one=("objects", "scenes"), files=("json",)),
    "export": Rules(folders=("out",)),
}


def check_arguments(command: str, args: argparse.Namespace, **values: Any) -> str | None:
    """The first problem with ``command``'s arguments ``args`` (None when there is none)
    by its :data:`RULES`. A keyword of ``values`` stands in for the namespace's attribute of
    that name (``scenes=config.scenes.count``: the scenes a config file asks for). Reads
    only, but for a temporary file made and removed at once to see that a folder takes one."""
    rules = RULES[command]

    def value(name: str) -> Any:
        return values[name] if name in values else getattr(args, name, None)

    def option(name: str) -> str:
        return "--" + name.replace("_", "-")

    for name in rules.not_negative:
        if (amount := value(name)) is not None and amount < 0:
            return f"{option(name)} must be >= 0, got {amount}"
    for name in rules.at_least_one:
        if (count := value(name)) is not None and count < 1:
            return f"{option(name)} must be >= 1, got {count}"
    for name in rules.positive:
        if (amount := value(name)) is not None and not amount > 0:
            return f"{option(name)} must be > 0, got {amount}"
    if not value("scenes"):
        given = [option(name) for name in rules.scene_options if value(name) is not None]
        if given:
            return f"{' and '.join(given)}: for scenes only, and none are asked (--scenes N)"
    for kinds, check in (
        (rules.files, file_problem),
        (rules.folders, folder_problem),
        (rules.stores, store_problem),
    ):
        for name in kinds:
            if (location := value(name)) is not None and (said := check(str(location))):
                joint = " " if said.startswith("is ") else ": "
                return f"{option(name)} {location}{joint}{said}"
    return None


def local_path(location: str) -> Path | None:
    """The path on this machine's disk that ``location`` names (a path or a ``file://``
    URL), or None for a URL of another filesystem (checked by whoever opens it)."""
    if location.startswith("file://"):
        return Path(location.removeprefix("file://"))
    return None if "://" in location else Path(location)


def file_problem(location: str) -> str | None:
    """Why a file cannot be written at ``location`` (None where it can, or where it is not
    on this machine's disk): it is a folder, or its folder is missing, a file, or takes no
    new file."""
    path = local_path(location)
    if path is None:
        return None
    if path.is_dir():
        return "is a folder, not a file"
    parent = path.absolute().parent
    if not parent.exists():
        return f"its folder {parent} does not exist"
    if not parent.is_dir():
        return f"{parent} is a file, not a folder"
    return _takes_files(parent)


def folder_problem(location: str, kind: str = "folder") -> str | None:
    """Why ``location`` cannot be a folder that files are written into (None where it can,
    or where it is not on this machine's disk): it is a file, it lies under a file, or the
    folder (or, for one still to be made, its nearest existing parent) takes no new file."""
    path = local_path(location)
    if path is None:
        return None
    if path.exists() and not path.is_dir():
        return f"is a file, not a {kind}"
    existing = path.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    return _takes_files(existing)


def store_problem(location: str) -> str | None:
    """Why ``location`` cannot be a local store (see :func:`folder_problem`)."""
    return folder_problem(location, "store")


def _takes_files(folder: Path) -> str | None:
    """Why ``folder`` takes no new file (read-only, full, not ours), or None. Tried: the
    permission bits do not bind every user (root), a read-only mount binds all."""
    try:
        handle, probe = tempfile.mkstemp(prefix=".datagen-check-", dir=folder)
    except OSError as err:
        return f"{folder} takes no new file ({err.strerror or err})"
    os.close(handle)
    os.unlink(probe)
    return None


def bench_parser() -> argparse.ArgumentParser:
    """The ``datagen bench`` argument parser (here, so that its arguments are checked
    before the bench's stack is imported)."""
    parser = argparse.ArgumentParser(
        prog="datagen bench",
        description="The whole service measured on this machine, every figure beside its "
        "baseline from the same run.",
    )
    parser.add_argument(
        "--quick", action="store_true", help="a smaller run (under a minute on 2 cores)"
    )
    parser.add_argument(
        "--cluster",
        action="store_true",
        help="with --quick: the scaling on a two-node loopback cluster too (the full run "
        "always measures it; starting the nodes takes about 20 s)",
    )
    parser.add_argument("--objects", type=int, help="objects end to end (default 10; quick 3)")
    parser.add_argument("--scenes", type=int, help="arranged scenes (default 10; quick 2)")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    return parser


def bench_arguments(argv: list[str] | None) -> argparse.Namespace | int:
    """``datagen bench``'s arguments, or the exit status 2 after saying in one line what is
    wrong with them (argparse's own errors exit 2 with its usage)."""
    args = bench_parser().parse_args(argv)
    if problem := check_arguments("bench", args):
        print(f"datagen bench: {problem}", file=sys.stderr)
        return 2
    return args


def refuse_unwritable_json(parser: argparse.ArgumentParser, path: Path | None) -> None:
    """A benchmark's ``--json`` refused through ``parser`` (exit 2, one line) when no file
    can be written there: checked before any measurement, since the figures come at the end."""
    if path is None:
        return
    problem = file_problem(str(path))
    if problem:
        parser.error(f"--json {path}: {problem}")


def shares_arguments(description: str, objects: int = 3, repeats: int = 3) -> argparse.Namespace:
    """The arguments of a focused "shares" benchmark (``--objects``, ``--repeats``,
    ``--json``), each bad one refused through the parser (exit 2, one line) before any
    measurement."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--objects", type=int, default=objects)
    parser.add_argument("--repeats", type=int, default=repeats)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.objects < 1 or args.repeats < 1:
        parser.error("--objects and --repeats must be at least 1")
    refuse_unwritable_json(parser, args.json)
    return args
