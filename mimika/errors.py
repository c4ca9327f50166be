"""The error hierarchy of mimika.

Every error that bad input can cause is a :class:`MimikaError`.  Each subclass also inherits
the built-in exception that fits, so ``except ValueError`` keeps working for callers that do
not know mimika.  Messages say what was expected and what came::

    raise TakeFormatError(f"markers must be (F, m, 3), got {a.shape}")

The command line turns any ``MimikaError`` into one line on stderr and exit status 2.
Recoverable oddities in files are warnings of class :class:`MimikaWarning`.
"""

from __future__ import annotations

import zipfile

__all__ = [
    "MimikaError",
    "MimikaWarning",
    "RecordError",
    "TakeFormatError",
    "MeshFormatError",
    "LayoutError",
    "RigError",
    "TriangulationError",
    "FiducialError",
    "RetargetError",
    "RenderError",
    "ExportError",
    "JobError",
    "OutputError",
    "NPZ_READ_ERRORS",
]

#: What ``np.load`` raises on a damaged, truncated or foreign .npy/.npz (besides FileNotFoundError,
#: which callers let through so the CLI names the missing file): readers turn these into one line.
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile)


class MimikaError(Exception):
    """Base class of every error mimika raises on bad input or an impossible request."""


class MimikaWarning(UserWarning):
    """A recoverable oddity in an input (for example a repaired header field)."""


class RecordError(MimikaError, ValueError):
    """An engine record was built from arrays of the wrong shape, dtype or content."""


class TakeFormatError(MimikaError, ValueError):
    """A marker file (C3D, CSV, TRC) is malformed, truncated or not of the claimed format."""


class MeshFormatError(MimikaError, ValueError):
    """A mesh file cannot be read, or holds no usable surface."""


class LayoutError(MimikaError, ValueError):
    """A marker layout file is malformed or inconsistent with a take or a rig."""


class RigError(MimikaError, ValueError):
    """A rig cannot be built, or does not fit the mesh or markers it is used with."""


class TriangulationError(RigError):
    """A marker triangulation (automatic or by hand) is invalid; the message names the markers."""


class FiducialError(MimikaError, ValueError):
    """Fiducial points cannot be found, or a given fiducial file is invalid."""


class RetargetError(MimikaError, ValueError):
    """A take cannot be retargeted onto the requested target."""


class RenderError(MimikaError, RuntimeError):
    """Rendering failed (no EGL context, a GL error, an unusable camera)."""


class ExportError(MimikaError, RuntimeError):
    """An export (USD, images, movies) could not be written."""


class JobError(MimikaError, ValueError):
    """A job file is invalid: the message names the key, the expected type and what came."""


class OutputError(MimikaError, ValueError):
    """An output path is unusable: it would overwrite an input or escape its folder."""
