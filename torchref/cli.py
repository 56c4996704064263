"""How every console script of the project fails: one line naming the problem, exit code 2.

A user who passes a bad argument or a broken checkpoint wants the reason, not a 20-line
traceback through the env's constructor; a developer who wants the traceback passes
``--debug``. Only the project's own errors (:class:`~torchref.exceptions.TorchRefError`) are
shortened: anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from .exceptions import TorchRefError

EXIT_USAGE = 2
"""Exit status of a run refused for bad input (as argparse uses for usage errors)."""


def run_cli(prog: str, main: Callable[[], object], argv: list[str] | None = None) -> None:
    """Run ``main()``; a :class:`TorchRefError` prints ``<prog>: error: <message>`` on stderr
    and exits with :data:`EXIT_USAGE`.

    Args:
        prog: The console script's name (``torchref-train``).
        main: The entry point; it parses ``sys.argv`` itself.
        argv: The process arguments (default ``sys.argv``); a ``--debug`` among them is
            removed before ``main`` sees them and lets the full traceback through.
    """
    argv = sys.argv if argv is None else argv
    debug = "--debug" in argv[1:]
    if debug:
        argv[1:] = [a for a in argv[1:] if a != "--debug"]
    try:
        main()
    except TorchRefError as err:
        if debug:
            raise
        message = " ".join(str(err).split())  # one line, whatever the message's layout
        print(f"{prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None
