"""The ``redpar`` console script (and ``python -m redpar``): signal handling from the first instruction.

:func:`main` installs the process-mode signal handling of :mod:`redpar._signals` before anything
else is imported (``import redpar`` is light; :mod:`redpar.cli` brings click, and each command
imports JAX and NumPy itself once its inputs are checked), then runs the click application, and
ends the process with :func:`redpar._signals.finish`: one line on stderr and ``128 + signum``
after SIGINT/SIGTERM, the command's exit code otherwise, and no interpreter teardown.  Any
exception that escapes the CLI — even from importing it — is one line on stderr and exit 70
(``REDPAR_DEBUG=1`` prints the traceback as well).
"""

from __future__ import annotations

import sys

from . import _signals


def main() -> None:
    """Entry point of the ``redpar`` console script; never returns."""
    _signals.install_process_handlers()
    code = 70
    try:
        from .cli import run

        code = run(sys.argv[1:])
    except SystemExit as exc:  # only from importing the CLI; run() handles its own
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 70)
    except BaseException as exc:  # noqa: BLE001 - the outermost handler: one line, exit 70
        from .errors import report_error

        code = report_error(exc)
    _signals.finish(code)
