"""Result files that are never half written, JSON that names its file, and process locks.

``atomic_write_text`` writes a sibling temporary file, flushes it to disk and renames it
over the target (``os.replace``), so a reader (or a run killed mid-write) sees the old
file or the new one, never a truncated one. ``read_json`` turns a parse error into a
ValueError naming the file. ``FileLock`` is an advisory ``fcntl.flock`` on a lock file
that records its holder (pid, host, command): the kernel drops the lock when the holder
exits, however it ends, so a killed process never leaves a lock that blocks the next run.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import pathlib
import socket
import sys
import tempfile
from typing import Any


def atomic_write_text(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Writes ``text`` to ``path`` through a temporary file in its directory and a rename."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | os.PathLike, obj: Any) -> pathlib.Path:
    """``obj`` as indented JSON at ``path`` (``atomic_write_text``)."""
    return atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """The JSON in ``path``; ValueError naming the file when it does not parse."""
    path = pathlib.Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err}); restore or delete it") from None


class LockedError(ValueError):
    """Another process holds the lock (its holder is in the message)."""


def _holder_text(path: pathlib.Path) -> str:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, json.JSONDecodeError):
        return "another process"
    if not info:
        return "another process"
    return f"pid {info.get('pid')} on {info.get('host')} ({info.get('command')})"


class FileLock:
    """An exclusive, non-blocking advisory lock on ``path`` for what it guards (``what``).

    ``acquire`` raises ``LockedError`` naming the holder when another process (or another
    ``FileLock`` of this one) holds it. The lock file is removed on ``release``; a lock
    file left by a killed process holds no lock and is taken over.

    Example:
        with FileLock(run_dir / ".lock", f"run directory {run_dir}"):
            ...
    """

    def __init__(self, path: str | os.PathLike, what: str):
        self.path = pathlib.Path(path)
        self.what = what
        self._file = None

    def acquire(self) -> FileLock:
        if self._file is not None:
            raise RuntimeError(f"{self.path} is already held by this FileLock")
        while True:
            f = open(self.path, "a+")  # noqa: SIM115 (held open while locked)
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                f.close()
                if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                raise LockedError(
                    f"{self.what} is in use by {_holder_text(self.path)} (lock {self.path}); "
                    "wait for it to finish or stop it"
                ) from None
            # The holder before may have removed the file between our open and flock:
            # then this lock is on a file nobody else sees; take the path's file instead.
            try:
                same = os.fstat(f.fileno()).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            f.close()
        f.seek(0)
        f.truncate()
        argv = getattr(sys, "orig_argv", sys.argv)  # python -m train.imitation ...
        command = " ".join([pathlib.Path(argv[0]).name, *argv[1:]]) if argv else ""
        f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": command}))
        f.flush()
        self._file = f
        return self

    def release(self) -> None:
        if self._file is None:
            return
        self.path.unlink(missing_ok=True)  # while held: a waiting opener then retries
        self._file.close()  # closing drops the flock
        self._file = None

    def __enter__(self) -> FileLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
