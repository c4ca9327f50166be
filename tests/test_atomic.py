"""Atomic outputs: all or nothing, usual permissions, never an input."""

from __future__ import annotations

import errno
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


@pytest.mark.parametrize("where", ["open", "close"])
def test_an_interrupt_as_or_after_the_temporary_is_made_leaves_nothing(tmp_path, monkeypatch, where):
    """A SIGTERM or Ctrl-C lands as an exception at the next point the interpreter checks for
    signals: right after os.open returns (before its result is stored), or in the os.close that
    follows. Either way the file it made must be removed."""
    import mimika._atomic as atomic

    real_open, real_close = os.open, os.close

    def interrupted_open(*args, **kwargs):
        real_close(real_open(*args, **kwargs))
        raise KeyboardInterrupt

    def interrupted_close(fd):
        real_close(fd)
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, where, interrupted_open if where == "open" else interrupted_close)
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "out.usdc"):
            pass  # never reached
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_a_clashing_temporary_name_is_an_error_and_not_removed(tmp_path, monkeypatch):
    """Only a temporary this call made is removed: another file that holds the name stays."""
    import mimika._atomic as atomic

    monkeypatch.setattr(atomic.secrets, "token_hex", lambda n: "0" * (2 * n))
    other = tmp_path / f".out.{'0' * 8}.tmp.txt"
    other.write_text("someone else's")
    with pytest.raises(FileExistsError):
        with atomic_path(tmp_path / "out.txt"):
            pass
    assert other.read_text() == "someone else's" and not (tmp_path / "out.txt").exists()


@pytest.mark.parametrize("mode", ["x", "xb"])
def test_exclusive_mode_creates_a_new_file_and_never_replaces_one(tmp_path, mode):
    """``"x"`` is open()'s exclusive creation: a new file is written whole; an existing one, or one
    that appears while the temporary is written, stays and the call fails, leaving no temporary."""
    data = "new" if mode == "x" else b"new"
    out = tmp_path / "out.txt"
    with atomic_open(out, mode) as fh:
        fh.write(data)
    assert out.read_text() == "new"
    with pytest.raises(FileExistsError):
        with atomic_open(out, mode) as fh:
            raise AssertionError("an existing output must be refused before anything is written")
    later = tmp_path / "later.txt"
    with pytest.raises(FileExistsError) as exc:
        with atomic_open(later, mode) as fh:
            fh.write(data)
            later.write_text("theirs")  # another process makes the file meanwhile
    assert exc.value.filename == str(later) and exc.value.filename2 is None  # the output, not the removed temporary
    assert later.read_text() == "theirs"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["later.txt", "out.txt"]


def test_exclusive_mode_without_hard_links_checks_before_the_rename(tmp_path, monkeypatch):
    """On a file system without hard links (os.link fails: FAT, some shares) a new file is still
    written whole, and one that appeared meanwhile is kept, the call failing on the output."""
    def no_link(src, dst):
        raise PermissionError(errno.EPERM, "Operation not permitted", str(src), None, str(dst))

    monkeypatch.setattr(os, "link", no_link)
    out = tmp_path / "out.txt"
    with atomic_open(out, "x") as fh:
        fh.write("new")
    assert out.read_text() == "new"
    later = tmp_path / "later.txt"
    with pytest.raises(FileExistsError) as exc:
        with atomic_open(later, "x") as fh:
            fh.write("new")
            later.write_text("theirs")
    assert exc.value.filename == str(later) and later.read_text() == "theirs"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["later.txt", "out.txt"]
