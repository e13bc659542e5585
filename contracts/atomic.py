"""Atomic file writing: the one helper every writer of the toolkit uses.

A file is written under a temporary name in its own folder, flushed to disk (``fsync``),
given the permissions of any new file (``0o666`` less the process umask: :func:`tempfile.mkstemp`
alone would leave ``0o600``) and renamed over the final name (:func:`os.replace`, atomic on
POSIX and Windows). A reader sees the old file or the new one, never half of one; a writer
that fails (an exception, ``KeyboardInterrupt``) removes its temporary file. A process killed
while writing leaves one behind: its name is ``NAME.XXXXXXXX.tmp`` (so a glob ``*.nc`` never
sees it; ``keep_suffix`` appends the final suffix for a writer that picks its format from
the name, and :func:`save_figure_atomic` tells matplotlib the format), and
:func:`remove_stray_temporaries` removes them (a resumed campaign calls it).

>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> write_text_atomic(folder / "a.txt", "hello\\n").read_text()
'hello\\n'
>>> with atomic_output(folder / "b.bin") as tmp:
...     _ = tmp.write_bytes(b"data")
>>> sorted(p.name for p in folder.iterdir())
['a.txt', 'b.bin']
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = [
    "atomic_output",
    "commit_temporary",
    "recording_writes",
    "default_mode",
    "remove_stray_temporaries",
    "save_figure_atomic",
    "stray_temporaries",
    "temporary_path",
    "write_atomic",
    "write_text_atomic",
]

# NAME.XXXXXXXX.tmp[SUFFIX]: eight characters of token_hex(4)
_STRAY = re.compile(r"^.+\.[0-9a-f]{8}\.tmp(\.[^.]+)?$")


_RECORDERS: list[list[Path]] = []
"""The lists of :func:`recording_writes` blocks open in this process."""


@contextlib.contextmanager
def recording_writes() -> Iterator[list[Path]]:
    """Within this block, every file committed by this module in this process is appended to
    the yielded list (in order, once each): what a command wrote, for its closing summary.
    Files written by other processes (a campaign's workers) are not seen."""
    seen: list[Path] = []
    _RECORDERS.append(seen)
    try:
        yield seen
    finally:
        _RECORDERS.remove(seen)


def _umask() -> int:
    """The process umask, read without changing it where the system says it (Linux
    ``/proc/self/status``); elsewhere set and restored at once."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o077)  # briefly: a file another thread makes meanwhile is private
    os.umask(mask)
    return mask


def default_mode() -> int:
    """The permission bits a new file gets in this process: ``0o666`` less the umask."""
    return 0o666 & ~_umask()


def temporary_path(path: str | os.PathLike, keep_suffix: bool = False) -> Path:
    """A fresh temporary name beside ``path``: ``NAME.XXXXXXXX.tmp`` (``keep_suffix``: with
    ``path``'s suffix appended); nothing is created but the folder, if missing.

    For a writer that streams into its file over a long time (a trajectory): write there, then
    :func:`commit_temporary`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tail = path.suffix if keep_suffix else ""
    return path.with_name(f"{path.name}.{secrets.token_hex(4)}.tmp{tail}")


def _fsync(path: Path, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:  # a folder that cannot be opened (Windows): the rename still happened
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def commit_temporary(tmp: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Move the finished temporary file ``tmp`` onto ``path``: fsync, permissions
    (:func:`default_mode`), :func:`os.replace`, fsync of the folder. Returns ``path``."""
    tmp, path = Path(tmp), Path(path)
    _fsync(tmp)
    os.chmod(tmp, default_mode())
    os.replace(tmp, path)
    _fsync(path.parent, directory=True)
    for seen in _RECORDERS:
        if path not in seen:
            seen.append(path)
    return path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, keep_suffix: bool = False) -> Iterator[Path]:
    """Context manager: yields a temporary path beside ``path`` to write; on a normal exit
    the file there becomes ``path`` (:func:`commit_temporary`), on an exception it is removed
    and the old ``path`` (if any) is untouched.

    Parameters
    ----------
    path : path
        The final file name (its folder is created if missing).
    keep_suffix : bool
        End the temporary name with ``path``'s suffix (for writers that read the format from
        the name).
    """
    path = Path(path)
    tmp = temporary_path(path, keep_suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer of {str(path)!r} wrote nothing")
        commit_temporary(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_atomic(
    path: str | os.PathLike, write: Callable[[Path], object], keep_suffix: bool = False
) -> Path:
    """Write ``path`` atomically: ``write(tmp)`` writes the temporary file (e.g.
    ``ds.to_netcdf``), then it replaces ``path`` (see :func:`atomic_output`). Returns ``path``."""
    path = Path(path)
    with atomic_output(path, keep_suffix) as tmp:
        write(tmp)
    return path


def save_figure_atomic(fig, path: str | os.PathLike, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)`` atomically, the format taken from ``path``'s suffix
    (``.png``, ``.pdf``, ``.svg``, ...). Returns ``path``."""
    path = Path(path)
    fmt = kwargs.pop("format", None) or (path.suffix.lstrip(".") or None)
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format=fmt, **kwargs))


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write the string ``text`` (UTF-8) to ``path`` atomically. Returns ``path``."""
    return write_atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def stray_temporaries(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Temporary files of :func:`atomic_output` left in ``folder`` by a killed process (and
    any ``*.part`` and ``*.tmp`` file, the names of earlier versions of the toolkit)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    files = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(
        p
        for p in files
        if p.is_file() and (_STRAY.match(p.name) or p.name.endswith((".part", ".tmp")))
    )


def remove_stray_temporaries(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Remove :func:`stray_temporaries` of ``folder``; returns the removed paths. Only for a
    folder no other process is writing into (a resumed campaign's, before it starts)."""
    removed = []
    for p in stray_temporaries(folder, recursive):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            removed.append(p)
    return removed
