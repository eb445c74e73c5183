"""Results folders on disk: atomic writes under unique names, and one writer at a time.

A crash (even ``kill -9``) leaves either the old file or the new one, never a half-written one;
two processes never share a temporary name; a folder being written by one process is refused to
another with one line naming the holder. The lock is an ``flock`` on ``DIR/.lock``, released by
the kernel when its process dies, so an interrupted run can be resumed at once.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["ResultsFolderError", "write_atomic", "folder_lock", "check_writable", "not_utf8"]

LOCK = ".lock"


class ResultsFolderError(ValueError):
    """A results folder that is foreign, corrupted, locked or belongs to another study."""


#: Held while a file is written and renamed into place: an interrupted command exits only
#: between writes (``jaxsmc.cli``), so every file it leaves is the old one or the new one.
WRITING = threading.RLock()


@functools.cache
def _mode() -> int:
    """The bits an ordinary new file gets (0666 less the umask), not mkstemp's 0600 (read once:
    reading the umask sets it, for every thread)."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def write_atomic(path, data) -> Path:
    """Write ``data`` (bytes, str, or a callable ``f -> None`` writing to a binary file) to
    ``path`` atomically: a uniquely named temporary in the same folder, fsync, rename, so the file
    is either absent (or its old version) or whole, even on a full disk or a crash. A failure is
    an OSError naming ``path``; the temporary is removed."""
    path = Path(path)
    with WRITING:
        tmp = None
        try:
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                os.fchmod(f.fileno(), _mode())
                if callable(data):
                    data(f)
                else:
                    f.write(data.encode() if isinstance(data, str) else data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            tmp = None
        except OSError as err:
            raise OSError(err.errno, f"cannot write {path}: {err.strerror or err}") from err
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
    return path


@contextlib.contextmanager
def folder_lock(folder):
    """Hold ``folder``'s writer lock for the block; ResultsFolderError when another holds it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK
    f = open(path, "a+")  # noqa: SIM115 - held open for the lock's lifetime
    try:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise ResultsFolderError(
                f"{folder} is being written by {holder}; wait for it to finish or use another --out"
            ) from None
        f.seek(0)
        f.truncate()
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.ctime()}
        f.write(f"jaxsmc process {info['pid']} on {info['host']} (since {info['since']})")
        f.flush()
        yield
    finally:
        f.close()  # releases the lock


def check_writable(path, what: str, *, folder: bool) -> None:
    """Refuse, before any work, an output ``path`` that cannot be written.

    ``folder``: ``path`` is a folder to create or fill (an existing file there is refused); else a
    file whose parent folder must exist (a folder there is refused).
    """
    path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            raise ValueError(f"{what} {path} is a file, not a folder")
        probe = path
        while not probe.exists():
            probe = probe.parent
        if not probe.is_dir():
            raise ValueError(f"{what} {path}: {probe} is a file, not a folder")
        _probe(probe, what, path)
    else:
        if path.is_dir():
            raise ValueError(f"{what} {path} is a folder; give a file name")
        parent = path.parent
        if not parent.is_dir():
            raise ValueError(f"{what} {path}: folder {parent} does not exist")
        _probe(parent, what, path)


def _probe(folder: Path, what: str, path: Path) -> None:
    # Try it: permission bits say nothing for root or on a read-only filesystem.
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".jaxsmc-probe.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise ValueError(f"{what} {path}: cannot write into {folder} ({err.strerror})") from None


def read_json(path, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ResultsFolderError(f"{what} {path} is corrupted ({err}); use another --out") from err


def not_utf8(err: UnicodeDecodeError) -> str:
    """What a UnicodeDecodeError says of a file, in words after its name."""
    return (
        f"is not UTF-8 text (byte 0x{err.object[err.start]:02x} at offset {err.start}); "
        "save it as UTF-8"
    )
