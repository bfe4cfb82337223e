"""The ``quadblf`` command's entry point: a Ctrl-C while quadblf is still imported.

Importing quadblf (NumPy, numba, the compiled kernels' cache) takes a second or
more; a Ctrl-C then, before :func:`quadblf.cli.main` has started, printed a
Python traceback of whatever import was under way (issue 30). This module,
outside the package so that importing it imports nothing of quadblf's, catches
that interrupt and exits as every interrupted command does: one line, 130.
"""

from __future__ import annotations

import sys


def main() -> int:
    """Import quadblf's command line and run it; a Ctrl-C during the import is one line."""
    try:
        from quadblf.cli import main as cli_main
    except KeyboardInterrupt:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C: no traceback either
        print("quadblf: interrupted", file=sys.stderr)
        return 130
    return cli_main()
