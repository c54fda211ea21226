"""Run directories that never lose data (used by ``jaxplat run``).

* ``--out DIR`` must be absent or empty; a non-empty directory is refused unless
  ``overwrite=True``, which replaces the previous *run* in it (the files its
  ``run.json`` lists, and the files the new run writes) and never touches anything
  else the user keeps there.
* The run is written into a hidden sibling staging directory (``.DIR.partial-XXXX``)
  and moved into ``DIR`` file by file only when it has finished, so a directory that
  holds ``summary.json`` always holds a complete run.
* ``run.json`` goes ``running`` -> ``ok`` | ``failed`` | ``interrupted`` (with the
  reason); a run that did not finish never leaves a ``summary.json`` behind.  A failed
  run into a new directory is moved there (without ``summary.json``) so its
  ``run.json`` and partial outputs can be read; a failed ``overwrite`` leaves the old
  run untouched and the partial one in the staging directory.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from ..errors import ConfigError
from ..io.atomic import write_text

__all__ = ["RunDirectory"]

#: Files every run writes besides what the study lists.
_RUN_FILES = ("config.json", "run.json", "summary.json")


class RunDirectory:
    """Staging and commit of one run's output directory (module docstring).

    Args:
        target: the ``--out`` directory.
        overwrite: replace a previous run in a non-empty ``target``.

    Raises:
        ConfigError: ``target`` is a file, is not empty (without ``overwrite``), or its
            parent cannot be written.
    """

    def __init__(self, target, overwrite: bool = False):
        self.target = Path(target)
        self.overwrite = bool(overwrite)
        t = self.target
        if t.exists() and not t.is_dir():
            raise ConfigError(f"--out {t}: exists and is not a directory")
        if t.is_dir() and any(t.iterdir()) and not overwrite:
            raise ConfigError(f"--out {t}: directory is not empty; pass --overwrite to replace the run in it "
                              "(other files are kept), or choose a new directory")
        parent = t.parent if str(t.parent) else Path(".")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.stage = Path(tempfile.mkdtemp(prefix=f".{t.name}.partial-", dir=parent))
        except OSError as e:
            raise ConfigError(f"--out {t}: cannot create the run directory: {e.strerror or e}") from None

    def write_json(self, name: str, obj) -> Path:
        return write_text(self.stage / name, json.dumps(obj, indent=1, default=str) + "\n")

    def commit(self, status: str) -> Path:
        """Move the staged run into the target (``status`` is what ``run.json`` says).

        Returns the directory where the run now lies.
        """
        t, stage = self.target, self.stage
        if status != "ok":
            (stage / "summary.json").unlink(missing_ok=True)
            if t.exists() and any(t.iterdir()):
                return stage  # keep the previous run untouched
            if t.exists():
                t.rmdir()
            os.replace(stage, t)
            return t
        t.mkdir(parents=True, exist_ok=True)
        old = set(_RUN_FILES)
        try:
            prev = json.loads((t / "run.json").read_text())
            old |= set(prev.get("files", []))
        except (OSError, ValueError, AttributeError):
            pass
        new = sorted(p.name for p in stage.iterdir())
        for name in sorted(old - set(new)):  # the previous run's files that this run does not replace
            p = t / name
            if p.is_file() or p.is_symlink():
                p.unlink()
            elif p.is_dir():
                shutil.rmtree(p)
        for name in new:
            dst = t / name
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(stage / name, dst)
        stage.rmdir()
        return t
