"""Atomic file writes: a reader never sees a half-written output file.

Each writer puts the data in a temporary file in the destination's directory (same file system), flushes
and fsyncs it, then renames it over the destination with :func:`os.replace` (atomic on POSIX and
Windows). On any failure the temporary file is removed and the destination is left untouched. Parent
directories are created as needed.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["atomic_write_bytes", "atomic_write_image", "atomic_write_json", "atomic_write_text"]


def _current_umask() -> int:
    # os.umask can only be read by setting it; done once at import, before worker threads exist.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path.

    Raises:
        InputError: ``path`` is a directory.
        OSError: the directory cannot be created or written.
    """
    p = Path(path)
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


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (no newline translation)."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as JSON (insertion order kept, indent 2, trailing newline) atomically.

    NaN/inf are refused (``allow_nan=False``) since they are not JSON; serialisation errors are raised
    before the destination is touched.
    """
    text = json.dumps(obj, indent=2, allow_nan=False, ensure_ascii=False) + "\n"
    return atomic_write_text(path, text)


def atomic_write_image(path: str | os.PathLike[str], img: np.ndarray, params: list[int] | None = None) -> Path:
    """Encode ``img`` with OpenCV in the format named by the file extension and write it atomically.

    ``img`` is ``(H, W)`` or ``(H, W, 3|4)`` BGR(A), uint8 or uint16 (16-bit for PNG/TIFF only).

    Raises:
        InputError: unknown extension or an image OpenCV cannot encode in that format.
    """
    import cv2

    p = Path(path)
    ext = p.suffix.lower()
    if not ext:
        raise InputError(f"{p}: no file extension, cannot choose an image format")
    try:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(img), params or [])
    except cv2.error as exc:
        raise InputError(f"{p}: cannot encode a {img.dtype} {img.shape} image as {ext} ({exc})") from None
    if not ok:
        raise InputError(f"{p}: OpenCV failed to encode a {img.dtype} {img.shape} image as {ext}")
    return atomic_write_bytes(p, buf.tobytes())
