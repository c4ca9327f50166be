"""Every subcommand's --help works and the top-level help lists them all."""

from __future__ import annotations

import pytest

from mimika.cli import COMMANDS, build_parser, main

NAMES = ["run", "info", "clean", "fiducials", "retarget", "rig", "render", "export-usd", "solve", "diff"]


def test_every_command_is_registered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(NAMES)
    assert len(COMMANDS) == len(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_help_exits_0(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert f"usage: mimika {name}" in capsys.readouterr().out


def test_no_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2


def test_info_help_names_every_kind_it_reads(capsys):
    """info reads a solve's curves CSV (docs/solve.md) but its --help named only takes, meshes,
    rigs, example shapes and USD exports."""
    with pytest.raises(SystemExit):
        main(["info", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "curves: the .csv of mimika solve" in out and "a solve's curves (.csv)" in out


@pytest.mark.parametrize("argv,prefix", [
    (["clean", "t.c3d", "-o", "o.csv", "--despik"], "--despik"),
    (["solve", "t.c3d", "--rig", "r.npz", "--shapes", "s.npz", "-o", "c.csv", "--exclusiv", "a,b"], "--exclusiv"),
    (["render", "t.c3d", "--rig", "r.npz", "-o", "f.####.png", "--siz", "64x64"], "--siz"),
])
def test_abbreviated_options_are_refused_not_guessed(argv, prefix, capsys):
    """argparse takes an unambiguous prefix by default; a script's prefix would change meaning
    the day an option sharing it is added, so every mimika parser refuses it."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"unrecognized arguments: {prefix}" in err and err.count("\n") == 1
