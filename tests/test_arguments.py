"""The argument checks every command shares (datagen/arguments.py), said in one line with
exit status 2 before any work: what each says. (That they come before Ray and the geometry
stack is imported: tests/test_driver.py.)"""

from __future__ import annotations

import os

import pytest

from gpnet_datagen.datagen.arguments import RULES, check_arguments
from gpnet_datagen.datagen.cli import build_parser, main


@pytest.fixture
def places(tmp_path, monkeypatch):
    """A file ``afile`` and a folder ``afolder`` in the working directory."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("a file\n")
    (tmp_path / "afolder").mkdir()
    return tmp_path


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["evaluate", "--out", "afile"], "--out afile is a file, not a folder"),
        (["evaluate", "--out", "afile/page"], "--out afile/page: {here}/afile is a file"),
        (["evaluate", "--json", "afolder"], "--json afolder is a folder, not a file"),
        (["evaluate", "--json", "no/r.json"], "--json no/r.json: its folder {here}/no does not"),
        (["evaluate", "--max-objects", "0"], "--max-objects must be >= 1, got 0"),
        (["evaluate", "--max-objects", "-1"], "--max-objects must be >= 1, got -1"),
        (["evaluate", "--support", "shelf"], "--support: for scenes only"),
        (["evaluate", "--scene-mode", "piled", "--support", "desk"], "--scene-mode and --support"),
        (["evaluate", "--scenes", "0"], "--scenes must be >= 1, got 0"),
        (["evaluate", "--seed", "-2"], "--seed must be >= 0, got -2"),
        (["run", "--support", "shelf"], "--support: for scenes only"),
        (["run", "--scenes", "0", "--scene-mode", "piled"], "--scene-mode: for scenes only"),
        (["run", "--collision-cache", "afile"], "--collision-cache afile is a file, not a store"),
        (["run", "--collision-cache", "afile/c.zarr"], "c.zarr: {here}/afile is a file, not a"),
        (["run", "--output", "afile"], "--output afile is a file, not a store"),
        (["run", "--lease-timeout", "0"], "--lease-timeout must be > 0, got 0.0"),
        (["annotate", "--output", "afile/x.zarr"], "--output afile/x.zarr: {here}/afile is a"),
        (["audit", "x.zarr", "--out", "afolder"], "--out afolder is a folder, not a file"),
        (["audit", "x.zarr", "--workers", "0"], "--workers must be >= 1, got 0"),
        (["report", "x.zarr", "--out", "afile"], "--out afile is a file, not a folder"),
        (["report", "x.zarr", "--out", "p", "--views", "0"], "--views must be >= 1, got 0"),
    ],
)
def test_each_check_says_what_is_wrong_in_one_line(places, capsys, args, said):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("datagen: ") and err.count("\n") == 1, err
    assert said.format(here=os.getcwd()) in err, err
    assert not (places / "x.zarr").exists()


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--json", "afolder"], "--json afolder is a folder, not a file"),
        (["--json", "afile/b.json"], "is a file, not a folder"),
        (["--objects", "0"], "--objects must be >= 1, got 0"),
        (["--scenes", "-1"], "--scenes must be >= 1, got -1"),
    ],
)
def test_the_bench_is_refused_before_it_measures(places, capsys, args, said):
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("datagen bench: ") and err.count("\n") == 1 and said in err, err


def test_a_config_that_asks_for_scenes_lets_run_take_scene_options(places):
    """--support without --scenes is refused only where no scenes are asked: a config's
    scenes.count stands in for --scenes, and an unset option is never refused."""
    args = build_parser().parse_args(["run", "--support", "shelf"])
    assert check_arguments("run", args, scenes=2) is None
    assert "for scenes only" in (check_arguments("run", args, scenes=0) or "")
    args = build_parser().parse_args(["run"])
    assert check_arguments("run", args) is None


def test_good_places_pass_and_every_rule_names_an_option_of_its_command(places):
    """A file in an existing folder, a folder to be made under one, a URL of another
    filesystem (checked where it is opened) pass; each rule's option is one its command's
    parser takes (a renamed option would otherwise go unchecked)."""
    args = build_parser().parse_args(
        ["evaluate", "--json", "afolder/r.json", "--out", "new/page", "--scenes", "1"]
    )
    assert check_arguments("evaluate", args) is None
    args = build_parser().parse_args(["run", "--output", "s3://bucket/x.zarr"])
    assert check_arguments("run", args, collision_cache="s3://bucket/cache.zarr") is None
    assert not list(places.glob(".datagen-check-*"))  # the probes are gone
    from gpnet_datagen.datagen.arguments import bench_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    for command, rules in RULES.items():
        sub = bench_parser() if command == "bench" else commands[command]
        dests = {action.dest for action in sub._actions}
        named = {name for kind in vars(rules).values() for name in kind}
        assert named <= dests, (command, named - dests)
