"""The ``teleprim`` console script (also ``python -m teleprim``).

SIGINT and SIGTERM are caught before anything else is imported: a signal that arrives while
the command line loads (click, then numpy and the rest on first use) ends the command with
one line and status 130 / 143 instead of a ``KeyboardInterrupt`` traceback.
"""

import signal
import sys


def main() -> int:
    """Run :func:`teleprim.cli.main` on ``sys.argv``; see there for the exit statuses."""
    pending: list[int] = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: pending.append(signum))
    from teleprim.cli import main as cli_main

    if pending:
        sys.stderr.write(f"teleprim: interrupted by {signal.Signals(pending[0]).name}; no output was written\n")
        return 128 + pending[0]
    # cli.main installs its own handlers first thing; until then a signal is still recorded.
    status = cli_main(pending=pending)
    # The command is over and has said so. Python's shutdown resets Python-level handlers to
    # the default, so a signal then would kill the process and report an interrupt after the
    # outputs were complete. SIG_IGN survives the shutdown (a signal mask would not do: any
    # thread, e.g. OpenBLAS's, may take the signal).
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    return status


if __name__ == "__main__":
    sys.exit(main())
