"""Atomic outputs: all or nothing, usual permissions, never an input."""

from __future__ import annotations

import os
import stat

import pytest

from mimika._atomic import atomic_open, atomic_path, check_not_input
from mimika.errors import OutputError


def test_success_renames_and_failure_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "out.txt"
    with atomic_open(out, "w") as fh:
        fh.write("x")
    assert out.read_text() == "x"
    with pytest.raises(RuntimeError):
        with atomic_open(out, "w") as fh:
            fh.write("half")
            raise RuntimeError("boom")
    assert out.read_text() == "x"
    assert sorted(p.name for p in out.parent.iterdir()) == ["out.txt"]


def test_temporary_keeps_the_suffix_and_output_gets_umask_permissions(tmp_path):
    with atomic_path(tmp_path / "f.usdc") as tmp:
        assert tmp.name.endswith(".usdc") and tmp.parent == tmp_path
        tmp.write_bytes(b"1")
    mode = stat.S_IMODE(os.stat(tmp_path / "f.usdc").st_mode)
    mask = os.umask(0)
    os.umask(mask)
    assert mode == 0o666 & ~mask


def test_refuses_to_overwrite_an_input(tmp_path):
    src = tmp_path / "take.c3d"
    src.write_bytes(b"")
    with pytest.raises(OutputError, match="would overwrite the input"):
        check_not_input(tmp_path / "." / "take.c3d", [src])
    check_not_input(tmp_path / "other.c3d", [src, None])
