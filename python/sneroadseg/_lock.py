"""One writer per output folder: an exclusive ``flock`` on a lock file that is removed when released.

``train`` (its run folder) and ``synth`` (the root a set is written into)
take the same lock, :data:`LOCK_NAME` in the folder, for the whole run. A
second writer is refused at once with :class:`FolderLocked` (a
``ValueError``) naming the holder, instead of mixing its files with the
first one's. The lock ends with the process, so a killed run never leaves
the folder locked (only an empty lock file, which the next run's release
removes).

Removing a lock file safely: the holder unlinks it while it still holds
the lock, and a locker that got the lock checks that the file it locked is
still the one at the path (a locker that opened it just before the unlink
would otherwise hold a lock on a deleted file while a third process locks
a new one); if not, it starts again.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> with lock_folder(d, "synth"):
...     (d / LOCK_NAME).is_file()
True
>>> (d / LOCK_NAME).exists()
False
"""
from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

#: The lock file of a folder that a run writes into (train and synth both take it).
LOCK_NAME = ".sneroadseg.lock"


class FolderLocked(ValueError):
    """Another run holds the folder's lock."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""
    return text.splitlines()[0][:200] if text else ""


@contextlib.contextmanager
def lock_folder(folder: str | os.PathLike, what: str, hint: str = "wait for it or choose another --out"
                ) -> Iterator[Path]:
    """Hold the exclusive lock of ``folder`` (created if needed) for the block; yields the lock file.

    ``what`` names this run in the lock file ("training", "synth"), so that a
    refused run can say who holds the folder. Raises :class:`FolderLocked`
    when another process holds it.
    """
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = _holder(path)
            word, _, rest = holder.partition(" ")
            who = f"another {word} run" + (f" ({rest})" if rest else "") if word else "another sneroadseg run"
            raise FolderLocked(f"{folder}: {who} is writing to this folder (it holds {path}); "
                               f"{hint}") from None
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder before us removed the file it had locked: lock the new one
    try:
        with contextlib.suppress(OSError):  # who holds it is for messages only; a full disk is
            os.ftruncate(fd, 0)             # reported by the run's first real write, naming it
            os.write(fd, f"{what} pid {os.getpid()}\n".encode())
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)  # while holding the lock (see the module docstring)
        os.close(fd)
