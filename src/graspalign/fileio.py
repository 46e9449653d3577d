"""File I/O at the package's edges: bounded reads of regular files, and atomic writes that never replace
an input.

Reads (:func:`open_regular`, :func:`read_bounded`): only regular files are opened (a named pipe, a device
such as ``/dev/zero``, a socket or a directory is refused, also behind a symlink, before anything is
read), the check is made on the opened descriptor (opened non-blocking, so a FIFO cannot block the
open), and every read stops at a size limit that the error message names.

Writes: each writer puts the data in a temporary file in the destination's directory (same file system),
flushes and fsyncs it, then renames it over the destination with :func:`os.replace` (atomic on POSIX and
Windows). On any failure the temporary file is removed and the destination is left untouched. Parent
directories are created as needed. ``protect`` names files that must not be replaced (the inputs the
output was made from): a destination that is one of them, also through a symlink or a hard link, is
refused with :class:`~graspalign.errors.InputError` before anything is written.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import numpy as np

from .errors import InputError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_image",
    "atomic_write_json",
    "atomic_write_text",
    "check_not_input",
    "check_regular",
    "file_key",
    "open_regular",
    "read_bounded",
    "same_file",
]

PathLike = str | os.PathLike[str]
_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a named pipe (FIFO)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def check_regular(path: PathLike, what: str) -> None:
    """Raise InputError unless ``path`` is an existing regular file (symlinks followed); nothing is opened.

    A named pipe, a device, a socket or a directory is refused with a message naming its kind and ``what``.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        raise InputError(f"{p}: cannot read {what} ({getattr(exc, 'strerror', None) or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: is {_kind(st.st_mode)}, expected a regular {what} file")


def open_regular(path: PathLike, what: str) -> IO[bytes]:
    """Open ``path`` for binary reading if it is a regular file (symlinks followed), else InputError.

    The file is stat'ed first (a clear message before any open), then opened with ``O_NONBLOCK`` (opening a
    FIFO for reading would otherwise wait for a writer) and checked again on the descriptor, so a file
    swapped for a pipe or device in between is refused too.

    Raises:
        InputError: missing, unreadable, or not a regular file (the message names the kind and ``what``).
    """
    p = Path(path)
    check_regular(p, what)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(p, flags)
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{p}: is {_kind(st.st_mode)}, expected a regular {what} file")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _size_text(n: int) -> str:
    return f"{n / 1e6:g} MB" if n >= 1_000_000 else f"{n} bytes"


def read_bounded(path: PathLike, what: str, limit: int, why: str = "") -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them (see :func:`open_regular`).

    The limit is enforced on what is read, not on the size the file system reports (``/proc`` files report
    0). ``why`` is appended to the message of a file over the limit (e.g. which option sets it).

    Raises:
        InputError: not a readable regular file, or larger than ``limit`` bytes.
    """
    p = Path(path)
    with open_regular(p, what) as f:
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise InputError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > limit:
        extra = f" {why}" if why else ""
        raise InputError(f"{p}: {what} file is larger than {_size_text(limit)}, the limit{extra}")
    return data


def file_key(path: PathLike) -> tuple[object, ...]:
    """What identifies the file ``path`` names: ``(device, inode)`` where it exists (symlinks followed, so
    symlinks and hard links to one file share it), else its resolved absolute path."""
    try:
        st = os.stat(path)
        return ("inode", st.st_dev, st.st_ino)
    except (OSError, ValueError):
        pass
    try:
        return ("path", os.path.normcase(os.path.realpath(path)))
    except (OSError, ValueError):
        return ("path", os.fspath(path))


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether two paths name the same file (see :func:`file_key`): the same inode and device where both
    exist (symlinks and hard links included), else the same resolved path."""
    return file_key(a) == file_key(b)


def check_not_input(path: PathLike, protect: Iterable[PathLike]) -> None:
    """Raise InputError when ``path`` is one of the files in ``protect`` (see :func:`same_file`)."""
    for q in protect:
        if q is not None and str(q) != "" and same_file(path, q):
            same = "" if os.fspath(q) == os.fspath(path) else f" (the same file as the input {q})"
            raise InputError(f"{path}: would overwrite an input file{same}; choose another output path")


def _current_umask() -> int:
    # os.umask can only be read by setting it; done once at import, before worker threads exist.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def atomic_write_bytes(path: PathLike, data: bytes, *, protect: Iterable[PathLike] = ()) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path.

    Raises:
        InputError: ``path`` is a directory or one of the files in ``protect`` (see :func:`check_not_input`).
        OSError: the directory cannot be created or written.
    """
    p = Path(path)
    check_not_input(p, protect)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, cannot write a file there")
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        # mkstemp makes the file 0600; give it the mode a plain open() would (or keep the old file's).
        try:
            mode = p.stat().st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o666 & ~_UMASK
        with os.fdopen(fd, "wb") as f:
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(p.parent)
    return p


def _fsync_dir(d: Path) -> None:
    """Persist the rename itself (POSIX); silently skipped where directories cannot be opened."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: PathLike, text: str, encoding: str = "utf-8", *, protect: Iterable[PathLike] = ()) -> Path:
    """Write ``text`` to ``path`` atomically (no newline translation)."""
    return atomic_write_bytes(path, text.encode(encoding), protect=protect)


def atomic_write_json(path: PathLike, obj: Any, *, protect: Iterable[PathLike] = ()) -> Path:
    """Write ``obj`` as JSON (insertion order kept, indent 2, trailing newline) atomically.

    NaN/inf are refused (``allow_nan=False``) since they are not JSON; serialisation errors are raised
    before the destination is touched.
    """
    text = json.dumps(obj, indent=2, allow_nan=False, ensure_ascii=False) + "\n"
    return atomic_write_text(path, text, protect=protect)


def atomic_write_image(
    path: PathLike, img: np.ndarray, params: list[int] | None = None, *, protect: Iterable[PathLike] = ()
) -> Path:
    """Encode ``img`` with OpenCV in the format named by the file extension and write it atomically.

    ``img`` is ``(H, W)`` or ``(H, W, 3|4)`` BGR(A), uint8 or uint16 (16-bit for PNG/TIFF only).

    Raises:
        InputError: unknown extension or an image OpenCV cannot encode in that format.
    """
    import cv2

    p = Path(path)
    protect = tuple(protect)
    check_not_input(p, protect)  # before the encoding work
    ext = p.suffix.lower()
    if not ext:
        raise InputError(f"{p}: no file extension, cannot choose an image format")
    try:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(img), params or [])
    except cv2.error as exc:
        raise InputError(f"{p}: cannot encode a {img.dtype} {img.shape} image as {ext} ({exc})") from None
    if not ok:
        raise InputError(f"{p}: OpenCV failed to encode a {img.dtype} {img.shape} image as {ext}")
    return atomic_write_bytes(p, buf.tobytes(), protect=protect)
