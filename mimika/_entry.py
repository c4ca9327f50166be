"""The ``mimika`` console script and ``python -m mimika``: Ctrl-C while the command line's modules
(numpy, scipy, USD, GL) are still being imported ends quietly with status 130, as it does once
a command runs (:func:`mimika.cli.main`), instead of a KeyboardInterrupt traceback."""

from __future__ import annotations

import sys

try:
    from mimika.cli import main as _cli_main
except KeyboardInterrupt:  # the process is ending: the half-imported modules are not used
    _cli_main = None


def main() -> int:
    if _cli_main is None:
        sys.stderr.write("mimika: interrupted\n")
        return 130
    return _cli_main()
