"""Atomic file writes: a temporary file beside the target, then ``os.replace``.

The one implementation of "never leave a truncated file in place of a good one",
used by every writer of the package (:mod:`jaxplat.io`, :mod:`jaxplat.plot`, the
CLI's run directories).  Kept free of heavy imports so the CLI can use it before JAX
loads.  What it does with the target:

* a regular file (or nothing) is replaced atomically;
* a symbolic link is never written through: the *link* is replaced by the new file (the
  file it pointed to, wherever it is, is left as it was), so a link planted in an output
  directory cannot make jaxplat write outside it;
* a character device (``/dev/null``, a terminal) and the process's own descriptors
  (``/dev/stdout``, ``/dev/fd/N``, ``/proc/self/fd/N``) cannot be replaced atomically: the
  bytes are written into it, as a shell's ``>`` would;
* a FIFO, a socket or a block device is refused (``OSError`` naming the target): writing
  would block forever or overwrite a disk, whoever planted it;
* a directory is refused (``IsADirectoryError`` naming the target);
* a new file gets the mode ``0666 & ~umask`` (the user's umask, as ``open`` would
  give it), a replaced file keeps its mode;
* an error names the target, never the temporary file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
import tempfile
from pathlib import Path

__all__ = ["replace_atomically", "write_bytes", "write_text", "current_umask", "short_name"]


def current_umask() -> int:
    """The process's umask, read without changing it (Linux: ``/proc/self/status``)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere: the classic read-by-setting (briefly process-wide)
    os.umask(mask)
    return mask


def short_name(name: str, limit: int = 64) -> str:
    """``name`` cut to at most ``limit`` UTF-8 bytes (for temporary names beside it)."""
    raw = name.encode("utf-8", "surrogateescape")
    if len(raw) <= limit:
        return name
    return raw[:limit].decode("utf-8", "ignore")


def _renamed(e: OSError, path: Path) -> OSError:
    """``e`` with the user's ``path`` as its file name (the same OSError subclass)."""
    return OSError(e.errno, e.strerror or str(e), str(path)) if e.errno else OSError(f"{path}: {e}")


#: Names of the process's own descriptors: written into, never replaced.
_DESCRIPTORS = ("/dev/stdout", "/dev/stderr", "/dev/fd/", "/proc/self/fd/")


def _target(path: Path):
    """``(kind, path to replace, stat of what is replaced or None)``: kind ``"replace"`` or
    ``"stream"`` (module docstring)."""
    try:
        lst = os.lstat(path)  # the entry itself: a link is not followed
    except FileNotFoundError:
        lst = None
    try:
        st = os.stat(path)  # what a link names (for a link to a directory)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, "Is a directory", str(path))
    if lst is not None and stat.S_ISLNK(lst.st_mode):
        if str(path.absolute()).startswith(_DESCRIPTORS):
            return "stream", path, st
        return "replace", path, None  # the link itself is replaced (a new file: the umask's mode)
    if lst is not None and stat.S_ISCHR(lst.st_mode):
        return "stream", path, lst
    if lst is not None and not stat.S_ISREG(lst.st_mode):  # a FIFO would block, a block device be overwritten
        raise OSError(errno.EINVAL, "not a regular file (a FIFO, socket or block device is never written)", str(path))
    return "replace", path, lst


@contextlib.contextmanager
def replace_atomically(path):
    """Yield a temporary path; on success its content replaces ``path`` (module docstring).

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    try:
        kind, real, st = _target(path)
    except OSError as e:
        raise _renamed(e, path) from None
    if kind == "stream":
        yield from _stream(path)
        return
    try:
        if str(real.parent) and not real.parent.exists():
            real.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{short_name(real.name)}.", suffix=".tmp", dir=real.parent or None)
    except OSError as e:
        raise _renamed(e, path) from None
    try:
        mode = stat.S_IMODE(st.st_mode) if st is not None else 0o666 & ~current_umask()
        os.fchmod(fd, mode)
        os.close(fd)
        fd = None
        yield Path(tmp)
        os.replace(tmp, real)
    except BaseException as e:
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename in (None, tmp):
            raise _renamed(e, path) from None
        raise


def _stream(path: Path):
    """Generator body of :func:`replace_atomically` for a target that is not a regular file."""
    tmpdir = tempfile.mkdtemp(prefix="jaxplat-out-")
    tmp = Path(tmpdir) / "data"
    try:
        yield tmp
        try:
            with open(tmp, "rb") as src, open(path, "wb") as dst:
                shutil.copyfileobj(src, dst)
        except OSError as e:
            raise _renamed(e, path) from None
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + ``os.replace``)."""
    path = Path(path)
    with replace_atomically(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))
