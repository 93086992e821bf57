"""The one atomic write: every file isotrack writes appears whole or not at all.

`atomic_path(path)` yields a temporary path beside `path` (same directory, so the final
rename is atomic; hidden name `.<name>.<random>.tmp`, mode 0o666 less the umask).
The caller writes it by any means (bytes, text, h5py, matplotlib, torch.save); on success it
is fsynced and renamed over `path`, on any exception (Ctrl-C and SIGTERM included) removed.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def file_mode() -> int:
    """Permission bits for new files: ``0o666`` less the process umask (mkstemp uses 0o600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextmanager
def atomic_path(path: str | os.PathLike[str], keep_suffix: bool = False) -> Iterator[Path]:
    """A temporary file beside `path` that replaces `path` when the block completes.
    `keep_suffix` ends the temporary's name with `path`'s suffix, for writers that pick a
    format by it (matplotlib, PIL)."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)
    suffix = ".tmp" + (path.suffix if keep_suffix else "")
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=directory)
    tmp = Path(name)
    try:
        os.fchmod(fd, file_mode())
        os.close(fd)
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # make the rename durable; not possible on every platform
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


#: Signals received inside `stop_on_signals` (see `check_interrupt`).
_PENDING: list[int] = []


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """The one signal handler: SIGTERM unwinds like Ctrl-C (KeyboardInterrupt) while the
    block runs, so every `atomic_path` on the way out removes its temporary file. A signal
    that lands while Python runs a weakref or GC callback has its exception swallowed
    ("Exception ignored in ..."); it is remembered, and long loops call `check_interrupt`."""

    def handler(signum, frame):
        _PENDING.append(signum)
        raise KeyboardInterrupt(f"signal {signum}")

    def unraisable(u):
        # That swallowed exception is ours and is raised again by `check_interrupt`: printing
        # its traceback ("Exception ignored in ...") would only alarm the user.
        if not (_PENDING and isinstance(u.exc_value, KeyboardInterrupt)):
            old_hook(u)

    old = signal.signal(signal.SIGTERM, handler)
    old_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
        sys.unraisablehook = old_hook
        _PENDING.clear()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if a signal arrived inside `stop_on_signals` whose exception
    was swallowed (call it once per unit of work of a long loop)."""
    if _PENDING:
        raise KeyboardInterrupt(f"signal {_PENDING[-1]}")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)
