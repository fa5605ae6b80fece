"""What the shell does to a command, answered as a command should: ``fusion-planner``, ``python -m
clients.cli`` and ``python -m clients.loadtest`` run their command through :func:`run_command`."""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Callable

#: what writing the output (stdout on a full disk, a quota, a dead device) fails with; each file a command names
#: itself is checked where it is written
_WRITE_ERRORS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO})
#: exit statuses: 130 (128 + SIGINT) after a Ctrl-C, 141 (128 + SIGPIPE) when stdout was closed early
#: (``| head -1``), as a shell reports a tool those signals ended
INTERRUPTED, BROKEN_PIPE = 130, 141


def run_command(command: Callable[[], int], prog: str) -> int:
    """``command()``'s exit status; a Ctrl-C, a reader that went away (``| head``) or an output that cannot
    be written (a full disk) end it with one line on stderr, not a traceback."""
    try:
        status = command()
        if sys.stdout is not None:  # None: started with stdout closed
            sys.stdout.flush()  # what is still buffered is written here, so its errors are caught here too
        return status
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:  # the reader has what it wanted: nothing to say (and nowhere to say it)
        _drop_stdout()
        return BROKEN_PIPE
    except OSError as exc:
        if exc.errno not in _WRITE_ERRORS:
            raise
        _drop_stdout()
        print(f"{prog}: error: cannot write the output: {exc.strerror or exc}", file=sys.stderr)
        return 2


def _drop_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush at exit does not fail (and print) again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no stdout at all (closed or None)
        pass
