"""``python -m jaxmoc`` and the ``jaxmoc`` command: the command line (:mod:`jaxmoc.cli`)."""

import signal
import sys

from .errors import exit_interrupted


def run() -> None:
    """The console script's entry point: Ctrl-C stops at once until :func:`jaxmoc.cli.main` has
    its own handler in place (nothing is written before), then the command line runs."""
    signal.signal(signal.SIGINT, exit_interrupted)
    from .cli import main

    sys.exit(main())


if __name__ == "__main__":
    run()
