"""The commands' one error tail (every ``python -m train.*`` and ``eval.*``)."""

from __future__ import annotations

import contextlib
import pathlib
from collections.abc import Callable, Iterator

from lab import rundir


@contextlib.contextmanager
def error_tail(
    *also: type[Exception], resume: Callable[[], tuple[pathlib.Path, str]] | None = None
) -> Iterator[None]:
    """Around a command's work: a ValueError (bad flags, names, paths or data: the errors
    that say what to change) or one of ``also`` ends the process with ``error: MESSAGE``
    on stderr and exit status 1, without a traceback. With ``resume`` (``() -> (run
    directory, what its steps count)``, asked only then), Ctrl-C ends it with one line
    saying where the run resumes from (``lab.rundir.exit_interrupted``)."""
    try:
        yield
    except (ValueError, *also) as err:
        raise SystemExit(f"error: {err}") from None
    except KeyboardInterrupt:
        if resume is None:
            raise
        rundir.exit_interrupted(*resume())
