"""Atomic file output shared by every writer: write to a temporary file, then rename.

Nothing is half written: a reader sees either the old file or the whole new one.  Writers
also refuse to overwrite a file that is one of the inputs of the same run.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path

from mimika.errors import OutputError

__all__ = ["atomic_path", "atomic_open", "check_not_input", "check_output_path", "PNG_COMPRESS_LEVEL"]

#: zlib level of every PNG mimika writes (frames, USD textures, heat maps): 1 encodes a 720p frame
#: in 35 ms instead of 85 ms at level 6, for files about 20 % larger (Blender's default PNG
#: compression, 15 %, is about the same).
PNG_COMPRESS_LEVEL = 1


def check_output_path(path: str | os.PathLike) -> Path:
    """Raise :class:`OutputError` unless a file can be written at ``path``: it is not a directory,
    and its nearest existing ancestor is a directory (so its folder exists or can be made).

    Commands with several outputs check them all before writing the first, so a bad one does
    not leave the others written.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"expected a file path for the output, got the directory {str(path)!r}")
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"cannot make the folder of the output {str(path)!r}: {str(parent)!r} is a file")
    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write the output {str(path)!r}: the folder {str(parent)!r} is not writable")
    return target


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str | None = None, exclusive: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The temporary file keeps ``path``'s suffix (or ``suffix``), so libraries that pick the
    format from the file name (USD, OpenEXR, Pillow) still see the right one.  On any error
    the temporary file is removed and ``path`` is untouched.

    ``exclusive``: ``path`` must not exist (``FileExistsError`` before anything is written), and
    the finished file is linked into place, so a file that appears there meanwhile is kept and
    the call fails with ``FileExistsError`` (on a file system without hard links, the check is
    made again just before the rename).
    """
    target = check_output_path(path)
    if exclusive and os.path.lexists(target):
        raise _exists(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    sfx = target.suffix if suffix is None else suffix
    # The name is chosen before the file is made, and the file made inside the ``try``: a
    # SIGTERM or Ctrl-C lands as an exception at the next point the interpreter checks for
    # signals, which can be right after ``os.open`` returns, before its result is stored. So
    # ``made`` is True from the start: with O_EXCL and a random name, a file at that name is this
    # call's own unless ``os.open`` said it existed (then it is someone else's and stays).
    tmp_path = target.parent / f".{target.stem}.{secrets.token_hex(4)}.tmp{sfx}"
    made, fd = True, None
    try:
        try:
            fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies: usual permissions
        except FileExistsError:
            made = False
            raise
        os.close(fd)
        fd = None
        yield tmp_path
        if exclusive:
            _link_into_place(tmp_path, target)
        else:
            os.replace(tmp_path, target)
    except OSError as exc:
        _remove(tmp_path, fd, made)
        if exc.filename is None and exc.errno is not None:  # a failed write (a full disk): name the output
            raise type(exc)(exc.errno, exc.strerror, str(target)) from None
        raise
    except BaseException:
        _remove(tmp_path, fd, made)
        raise


def _exists(target: Path) -> FileExistsError:
    """The refusal of an exclusive output that exists, naming the output."""
    return FileExistsError(errno.EEXIST, "the output exists already", str(target))


def _link_into_place(tmp_path: Path, target: Path) -> None:
    """Move ``tmp_path`` to ``target`` unless ``target`` exists (``FileExistsError``)."""
    try:
        os.link(tmp_path, target)  # fails if target exists, atomically
    except FileExistsError:  # named by the output, as the other refusals are, not by the temporary
        raise _exists(target) from None
    except OSError:  # no hard links here (FAT, some network shares): check, then rename
        if os.path.lexists(target):
            raise _exists(target) from None
        os.replace(tmp_path, target)
        return
    tmp_path.unlink()


def _remove(tmp_path: Path, fd: int | None, made: bool) -> None:
    """Close a still-open temporary (Windows cannot remove an open file) and remove it if this
    call made it; neither may hide the error or interrupt that got here."""
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)
    if made:
        with contextlib.suppress(OSError):
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs) -> Iterator:
    """Open a temporary file beside ``path`` for writing; rename it onto ``path`` on success.

    Mode ``"x"`` (``"xb"``, ...) is exclusive creation as :func:`open` has it: ``path`` must not
    exist, before the write or when the file is put in place (``FileExistsError``).
    """
    if not any(c in mode for c in "wx"):
        raise ValueError(f"atomic_open is for writing, got mode {mode!r}")
    exclusive = "x" in mode
    with atomic_path(path, exclusive=exclusive) as tmp:
        with open(tmp, mode.replace("x", "w") if exclusive else mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def check_not_input(output: str | os.PathLike, inputs: Iterable[str | os.PathLike]) -> None:
    """Raise :class:`OutputError` when ``output`` is the same file as one of ``inputs``, or cannot
    be written (:func:`check_output_path`). Commands call it for every output before writing any."""
    check_output_path(output)
    out = Path(output).resolve()
    for inp in inputs:
        if inp is None:
            continue
        p = Path(inp).resolve()
        if out == p or (out.exists() and p.exists() and os.path.samefile(out, p)):
            raise OutputError(f"output {str(output)!r} would overwrite the input {str(inp)!r}")
