"""One run per folder: ``DIR/.run.lock`` holds the PID of the run writing into DIR.

The lock is an ``flock`` on that file, so it is exact: the kernel drops it when its
process ends, however it ends; a lock file left by a killed run is taken over with a
warning. Taking it also proves the folder is writable, before Taichi starts.
"""

from __future__ import annotations

import fcntl
import os
import sys
import time
from pathlib import Path

from .args import InputError

LOCK = ".run.lock"


def _pid_in(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def holder(folder: Path) -> int | None:
    """The PID of the live run holding ``folder``, or None (no lock, or a stale one)."""
    path = Path(folder) / LOCK
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except BlockingIOError:
        return _pid_in(path) or -1
    finally:
        os.close(fd)


def in_use(folder: Path, pid: int) -> InputError:
    who = f"PID {pid}" if pid > 0 else "another process"
    return InputError(
        f"--out {folder}: in use by another run ({who}, lock file {Path(folder) / LOCK}); "
        "wait for it to end or choose another --out"
    )


class RunLock:
    """Held from ``acquire`` until ``release`` or the end of the process."""

    def __init__(self, folder: Path):
        self.folder, self.path, self.fd = Path(folder), Path(folder) / LOCK, None

    def acquire(self):
        tries = 0
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise InputError(f"--out {self.folder}: cannot write into the folder ({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                tries += 1
                if tries < 5:  # another start's ``holder`` probe holds it for an instant
                    time.sleep(0.02)
                    continue
                raise in_use(self.folder, _pid_in(self.path) or -1) from None
            # a run that released it meanwhile unlinked the file: lock the one now at the path
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        stale = _pid_in(self.path)
        if stale is not None and stale != os.getpid():
            print(
                f"taichi_sph: warning: --out {self.folder}: taking over the lock of run PID {stale}, "
                "which no longer runs",
                file=sys.stderr,
            )
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError as exc:
            os.close(fd)
            raise InputError(f"--out {self.folder}: cannot write into the folder ({exc.strerror})") from None
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)  # while still locked, so no one locks the old file
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
