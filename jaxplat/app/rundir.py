"""Run directories that never lose data (used by ``jaxplat run``).

* ``--out DIR`` must be absent or empty; a non-empty directory is refused unless
  ``overwrite=True``.  Everything that can be checked is checked before the work
  starts: ``DIR`` is a directory (a symbolic link to one is followed, and stays a
  link), it can be written, and its name fits the file system.
* The run is written into a hidden staging directory *inside* ``DIR``
  (``DIR/.jaxplat-partial-XXXX``: same file system, short name) and moved into ``DIR``
  file by file only when it has finished, ``run.json`` and then ``summary.json`` last,
  so a directory that holds ``summary.json`` always holds a complete run.
* The commit never replaces or deletes an entry of ``DIR`` that appeared or changed
  while the run was going: it then leaves ``DIR`` untouched, keeps the finished run in
  its staging directory and says so (:class:`RunConflict`).  Without ``overwrite`` the
  directory must still be empty.
* ``overwrite`` replaces the entries the new run writes (files, never a directory of
  the user's: a name clash with a directory is a conflict) and removes the files of the
  previous run that the new one does not write -- only those that are *provably* the
  previous run's: a name that a study writes (:mod:`jaxplat.app.studies.outputs`: the
  manifest is in the code, so a planted ``run.json`` cannot claim ``.git/HEAD``), listed
  in its ``run.json`` ``checksums`` under a plain relative path (no ``..``, not
  absolute), reached through real directories (no symbolic link), a regular file, with
  exactly the recorded SHA-256.  ``run.json``'s ``files`` list is never trusted; anything
  else is kept, and a folder is removed only when a study creates it and it is empty.
* ``run.json`` goes ``running`` -> ``ok`` | ``failed`` | ``interrupted`` (with the
  reason); a run that did not finish never leaves a ``summary.json`` behind.  A failed
  run into a new or empty directory is moved there (without ``summary.json``) so its
  ``run.json`` and partial outputs can be read; a failed ``overwrite`` leaves the old
  run untouched and the partial one in the staging directory.
* Directories are created with the user's umask (``mkdir``), files keep the modes
  their writers gave them (:mod:`jaxplat.io.atomic`: ``0666 & ~umask``).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path, PurePosixPath

from ..errors import ConfigError, RunConflict
from ..io.atomic import current_umask, write_text
from .studies.outputs import owned_folder, owned_name

__all__ = ["RunDirectory", "RunConflict", "STAGE_PREFIX", "safe_relative"]

#: Prefix of the hidden staging directory inside ``--out``.
STAGE_PREFIX = ".jaxplat-partial-"
#: Written last, in this order.
_LAST = ("run.json", "summary.json")
#: A previous ``run.json`` larger than this is not read (it is not one of ours).
_MAX_RUN_JSON = 64 << 20


def safe_relative(name) -> PurePosixPath | None:
    """``name`` as a relative path that stays inside its directory, else ``None``.

    Refused: non-strings, empty names, NUL bytes, absolute paths, and any component that
    is empty, ``.`` or ``..``.
    """
    if not isinstance(name, str) or not name or "\x00" in name or name.startswith("/"):
        return None
    parts = name.split("/")
    if any(p in ("", ".", "..") for p in parts):
        return None
    return PurePosixPath(*parts)


def _identity(st: os.stat_result) -> tuple:
    return (stat.S_IFMT(st.st_mode), st.st_ino, st.st_dev, st.st_size, st.st_mtime_ns)


def _snapshot(d: Path, skip: str | None = None) -> dict:
    """``{name: identity}`` of the entries of ``d`` (links not followed)."""
    out = {}
    with os.scandir(d) as it:
        for e in it:
            if e.name != skip:
                out[e.name] = _identity(e.stat(follow_symlinks=False))
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    with os.fdopen(fd, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


def _reached(root: Path, rel: str, is_kind) -> Path | None:
    """``root / rel`` when every folder on the way is a real folder (``lstat``: no symbolic
    link) and the entry itself passes ``is_kind`` (``stat.S_ISREG``, ``stat.S_ISDIR``), else None."""
    parts = safe_relative(rel)
    if parts is None:
        return None
    p = root
    for i, part in enumerate(parts.parts):
        p = p / part
        try:
            mode = os.lstat(p).st_mode
        except OSError:
            return None
        if not (is_kind if i == len(parts.parts) - 1 else stat.S_ISDIR)(mode):
            return None
    return p


def _name_limits(d: Path) -> tuple[int, int]:
    try:
        return os.pathconf(d, "PC_NAME_MAX"), os.pathconf(d, "PC_PATH_MAX")
    except (OSError, ValueError):
        return 255, 4096


def _previous_checksums(t: Path) -> dict:
    """The ``checksums`` of ``t/run.json`` when it is a plain, small JSON file, else ``{}``."""
    p = t / "run.json"
    try:
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_RUN_JSON:
            return {}
        prev = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return {}
    sums = prev.get("checksums") if isinstance(prev, dict) else None
    if not isinstance(sums, dict):
        return {}
    return {k: v for k, v in sums.items()
            if isinstance(v, str) and safe_relative(k) is not None and owned_name(str(safe_relative(k)))}


class RunDirectory:
    """Staging and commit of one run's output directory (module docstring).

    Args:
        target: the ``--out`` directory (as the user spelled it: messages name it).
        overwrite: replace a previous run in a non-empty ``target``.

    Attributes:
        stage: where the run writes its files until :meth:`commit`.

    Raises:
        ConfigError: ``target`` is not a directory, is not empty (without
            ``overwrite``), cannot be created or written, or its name is too long.
    """

    def __init__(self, target, overwrite: bool = False):
        self.target = Path(target)
        self.overwrite = bool(overwrite)
        t = self.target
        self._label = f"--out {target}"
        if str(target).strip() == "":
            raise ConfigError("--out: empty directory name")
        try:
            st = os.stat(t)
        except FileNotFoundError:
            st = None
            if t.is_symlink():
                raise ConfigError(f"{self._label}: a symbolic link to {os.readlink(t)}, which does not "
                                  "exist") from None
        except NotADirectoryError:
            raise ConfigError(f"{self._label}: a parent of it is not a directory") from None
        except OSError as e:
            raise ConfigError(f"{self._label}: {e.strerror or e}") from None
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"{self._label}: exists and is not a directory")
        self.real = Path(os.path.realpath(t))
        self._check_names()
        self.created = st is None
        if st is None:
            try:
                self.real.mkdir(parents=True)  # the user's umask
            except FileExistsError:
                raise ConfigError(f"{self._label}: appeared while being created; run again") from None
            except OSError as e:
                raise ConfigError(f"{self._label}: cannot create the directory: {e.strerror or e}") from None
        try:
            self.before = _snapshot(self.real)
        except OSError as e:
            self._undo_create()
            raise ConfigError(f"{self._label}: cannot read the directory: {e.strerror or e}") from None
        if self.before and not overwrite:
            self._undo_create()
            stale = sorted(n for n in self.before if n.startswith(STAGE_PREFIX))
            if stale and len(stale) == len(self.before):
                raise ConfigError(f"{self._label}: directory is not empty: it holds the staging directory of "
                                  f"another run, still running or one that did not finish "
                                  f"({os.path.join(str(target), stale[0])}: its run.json says which); wait for it, "
                                  "move it away or pass --overwrite (it is kept), or choose a new directory")
            raise ConfigError(f"{self._label}: directory is not empty; pass --overwrite to replace the run in it "
                              "(other files are kept), or choose a new directory")
        self.previous = _previous_checksums(self.real) if self.before else {}
        try:
            self.stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=self.real))
            os.chmod(self.stage, 0o777 & ~current_umask())
        except OSError as e:
            self._undo_create()
            raise ConfigError(f"{self._label}: cannot write in the directory: {e.strerror or e}") from None

    # ------------------------------------------------------------------ checks
    def _check_names(self) -> None:
        real = self.real
        anchor = next((p for p in (real, *real.parents) if p.exists()), Path("/"))
        name_max, path_max = _name_limits(anchor)
        for part in real.parts:
            if len(part.encode("utf-8", "surrogateescape")) > name_max:
                raise ConfigError(f"{self._label}: the name {part[:40]}... is too long "
                                  f"({len(part.encode('utf-8', 'surrogateescape'))} bytes; the file system "
                                  f"allows {name_max})")
        # room for the staging directory and the longest file a study writes inside it
        need = len(str(real).encode("utf-8", "surrogateescape")) + len(STAGE_PREFIX) + 8 + 64
        if need >= path_max:
            raise ConfigError(f"{self._label}: the path is too long for the run's files "
                              f"({need} bytes with them; the file system allows {path_max})")

    def _undo_create(self) -> None:
        if self.created:
            with contextlib.suppress(OSError):
                self.real.rmdir()

    def where(self, path) -> str:
        """``path`` (inside the staging directory) as the user will find it in ``--out``."""
        p = str(path)
        s = str(self.stage)
        if p == s:
            return str(self.target)
        if p.startswith(s + os.sep):
            return os.path.join(str(self.target), p[len(s) + 1:])
        return p

    # ------------------------------------------------------------------ writing
    def write_json(self, name: str, obj) -> Path:
        """``obj`` as strict JSON in the staging directory (``NaN``/``inf`` refused)."""
        try:
            return write_text(self.stage / name, json.dumps(obj, indent=1, default=str, allow_nan=False) + "\n")
        except OSError as e:
            raise ConfigError(f"{self._label}: cannot write {name}: {e.strerror or e}") from None

    def manifest(self, exclude=("run.json",)) -> tuple[list, dict]:
        """``(top-level names, {relative path: "sha256:..."})`` of the staged files.

        ``run.json`` records both: the checksums are how a later ``overwrite`` proves
        which files this run wrote.
        """
        names = sorted(p.name for p in self.stage.iterdir())
        sums = {}
        for root, dirs, files in os.walk(self.stage):
            dirs.sort()
            rel_root = Path(root).relative_to(self.stage)
            for f in sorted(files):
                rel = (rel_root / f).as_posix()
                if rel in exclude:
                    continue
                p = Path(root) / f
                if stat.S_ISREG(os.lstat(p).st_mode):
                    sums[rel] = _sha256(p)
        return names, sums

    def unowned(self, kind: str) -> list:
        """Staged files whose names are not in ``kind``'s output manifest
        (:mod:`jaxplat.app.studies.outputs`): a later ``--overwrite`` would keep them."""
        return sorted(rel for rel in self._staged_files("") if not owned_name(rel, (kind,)))

    # ------------------------------------------------------------------ commit
    def commit(self, status: str) -> Path:
        """Move the staged run into the target (``status`` is what ``run.json`` says).

        Returns the directory where the run now lies (``--out``, or the staging
        directory when the previous run is kept).

        Raises:
            RunConflict: ``--out`` changed during the run (module docstring); the run is
                left in the staging directory, ``--out`` untouched.
        """
        stage, real = self.stage, self.real
        if status != "ok":
            (stage / "summary.json").unlink(missing_ok=True)
        now = _snapshot(real, skip=stage.name)
        changed = sorted(n for n, ident in now.items() if self.before.get(n) != ident)
        if not self.before:
            if now:
                raise self._conflict(changed, "appeared in it during the run")
        elif status != "ok":
            return stage  # a failed overwrite: the previous run stays untouched
        new = sorted(p.name for p in stage.iterdir())
        clash = [n for n in new if n in changed]
        if clash:
            raise self._conflict(clash, "appeared or changed in it during the run")
        trash = Path(tempfile.mkdtemp(prefix=".previous-", dir=stage))
        journal = []  # (src, dst): undone in reverse on failure
        try:
            self._check_tree(stage, real, exclude=trash.name)
            if "summary.json" in new and (real / "summary.json").exists():
                self._move(real / "summary.json", trash / "summary.json", journal)  # no stale summary meanwhile
            self._remove_previous(real, trash, journal, keep=set(self._staged_files(trash.name)), changed=changed)
            order = [n for n in new if n not in _LAST and n != trash.name] + [n for n in _LAST if n in new]
            for n in order:
                self._place(stage / n, real / n, trash, journal)
        except BaseException:
            for src, dst in reversed(journal):
                with contextlib.suppress(OSError):
                    if src is None:
                        os.rmdir(dst)  # a folder this commit made (empty again by now)
                    else:
                        os.replace(dst, src)
            raise
        self._prune_previous_dirs(real)
        shutil.rmtree(stage, ignore_errors=True)  # the staging directory: the trash and emptied folders
        return self.target

    def _conflict(self, names, what) -> RunConflict:
        shown = ", ".join(names[:5]) + (f" (and {len(names) - 5} more)" if len(names) > 5 else "")
        return RunConflict(f"{self._label}: {shown} {what}; nothing in it was replaced or deleted; this run is "
                           f"in {os.path.join(str(self.target), self.stage.name)}")

    def _staged_files(self, skip: str) -> list:
        out = []
        for root, _dirs, files in os.walk(self.stage):
            rel_root = Path(root).relative_to(self.stage)
            if rel_root.parts[:1] == (skip,):
                continue
            out += [(rel_root / f).as_posix() for f in files]
        return out

    def _check_tree(self, src: Path, dst: Path, exclude: str | None = None) -> None:
        """Refuse (before anything moves) a staged entry whose place is a directory of the user's
        (for a file) or not a real directory (for a directory)."""
        for entry in sorted(os.listdir(src)):
            if entry == exclude:
                continue
            s, d = src / entry, dst / entry
            try:
                dst_st = os.lstat(d)
            except FileNotFoundError:
                continue
            s_dir = stat.S_ISDIR(os.lstat(s).st_mode)
            d_dir = stat.S_ISDIR(dst_st.st_mode)
            if s_dir and d_dir:
                self._check_tree(s, d)
            elif s_dir or d_dir:
                rel = d.relative_to(self.real).as_posix()
                kind = "a directory" if d_dir else "not a directory"
                raise self._conflict([rel], f"is {kind} in it, and this run writes a "
                                            f"{'directory' if s_dir else 'file'} there")

    def _move(self, src: Path, dst: Path, journal: list) -> None:
        os.replace(src, dst)
        journal.append((src, dst))

    def _place(self, src: Path, dst: Path, trash: Path, journal: list) -> None:
        """Move one staged entry to ``dst`` (replacing a file or link there; merging a directory)."""
        if stat.S_ISDIR(os.lstat(src).st_mode):
            try:
                os.mkdir(dst)
                made = True
            except FileExistsError:
                made = False
            if made:
                journal.append((None, dst))
            for entry in sorted(os.listdir(src)):
                self._place(src / entry, dst / entry, trash, journal)
            return
        if os.path.lexists(dst):  # an entry being replaced: kept in the trash until the commit succeeds
            keep = trash / f"{len(journal)}-{dst.name}"
            self._move(dst, keep, journal)
        try:  # never clobber: a hard link fails if something took the name meanwhile
            os.link(src, dst, follow_symlinks=False)
            os.unlink(src)
        except OSError as e:
            if e.errno == errno.EEXIST:
                raise self._conflict([dst.relative_to(self.real).as_posix()], "appeared in it during the "
                                     "commit") from None
            if os.path.lexists(dst):
                raise
            os.replace(src, dst)  # a file system without hard links
        journal.append((src, dst))

    def _remove_previous(self, real: Path, trash: Path, journal: list, keep: set, changed: list) -> None:
        """Move the previous run's provable files that this run does not rewrite into ``trash``."""
        for rel, digest in sorted(self.previous.items()):
            if rel in keep or rel.split("/")[0] in changed:
                continue
            p = _reached(real, rel, stat.S_ISREG)
            if p is None:
                continue
            try:
                if _sha256(p) != digest:
                    continue
            except OSError:
                continue
            self._move(p, trash / f"{len(journal)}-{p.name}", journal)

    def _prune_previous_dirs(self, real: Path) -> None:
        """Remove the folders of the previous run that are now empty (never a non-empty one)."""
        dirs = {str(p) for rel in self.previous for p in PurePosixPath(rel).parents if str(p) != "."}
        for d in sorted((d for d in dirs if owned_folder(d)), key=lambda x: -x.count("/")):
            path = _reached(real, d, stat.S_ISDIR)
            if path is not None and not any(path.iterdir()):
                with contextlib.suppress(OSError):
                    path.rmdir()
