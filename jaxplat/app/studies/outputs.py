"""The names of the files each study writes: the proof of ownership behind ``--overwrite``.

Plain data (no study code is imported), read by :class:`jaxplat.app.rundir.RunDirectory`.
A previous run's ``run.json`` can be written by anyone who can write ``--out``, so what it
says is never proof that jaxplat wrote a file.  ``--overwrite`` removes a file of the
previous run only when

* its relative path matches a name below, which is in the code, not in the file:
  a file that no study writes (``.git/HEAD``, ``notes.txt``, ``data/raw.csv``) is never
  removed, whatever a ``run.json`` claims;
* it is a regular file reached through real folders (no symbolic link), and
* its SHA-256 equals the one the previous ``run.json`` records for it (so a file of ours
  that the user edited since is kept too).

A folder is removed only when it is one a study creates (``FOLDERS``) and it is empty.
Patterns are :func:`fnmatch.fnmatchcase` patterns on the POSIX relative path, without
``/`` in a ``*`` (each pattern names one folder level).
"""

from __future__ import annotations

from fnmatch import fnmatchcase

__all__ = ["OUTPUTS", "COMMON", "FOLDERS", "owned_name", "owned_folder"]

#: Written by every run (``jaxplat run`` itself).
COMMON = ("config.json", "run.json", "summary.json")

#: ``{experiment kind: names (patterns) of the files its study writes into --out}``.
OUTPUTS: dict[str, tuple[str, ...]] = {
    "paper": ("plant.npz", "plant_full.npz", "controller.npz", "plant_eval.npz", "model.json",
              "fig7_disturbances.png", "fig8_sensors.png", "fig9_actuators.png", "frf_closed_vs_open.png",
              "transmissibility.png", "rwa_motion_frf.png", "modes.png"),
    "optimize": ("design.json", "model.json", "plant.npz", "plant_full.npz", "controller.npz", "history.json",
                 "history.png", "frf_rwa_before_after.png", "frf_base_before_after.png",
                 "frf_sensors_before_after.png", "transmissibility.png", "geometry_before_after.png", "pareto.json",
                 "pareto.png"),
    "robust": ("design.json", "model.json", "plant_eval.npz", "controller.npz", "samples.npz", "history.json",
               "history.png", "frf.png", "geometry_before_after.png", "pareto.json", "pareto.png"),
    "rwa": ("sweep.npz", "waterfall.png", "waterfall_base_force.png", "campbell.png", "sweep_rms.png"),
    "montecarlo": ("samples.npz", "hist_min_attenuation.png", "hist_attenuation_per_sensor.png",
                   "hist_frequencies.png", "hist_spectral_radius.png"),
    "controllers": ("controller.npz", "plant_eval.npz", "table.md", "pareto.png", "synthesis.png", "frf.png",
                    "controllers/*.npz"),
}

#: Folders a study creates inside ``--out`` (removed by ``--overwrite`` only when empty).
FOLDERS = frozenset(p.rsplit("/", 1)[0] for names in OUTPUTS.values() for p in names if "/" in p)


def _match(rel: str, pattern: str) -> bool:
    parts, pat = rel.split("/"), pattern.split("/")
    return len(parts) == len(pat) and all(fnmatchcase(a, b) for a, b in zip(parts, pat, strict=True))


def owned_name(rel: str, kinds=None) -> bool:
    """Whether the relative POSIX path ``rel`` is the name of a file a study writes.

    Args:
        rel: path relative to ``--out`` (``"summary.json"``, ``"controllers/lqg.npz"``).
        kinds: the experiment kinds to consider (default: every kind: ``--overwrite`` may
            replace a run of another kind).
    """
    kinds = OUTPUTS if kinds is None else kinds
    names = COMMON + tuple(p for k in kinds for p in OUTPUTS[k])
    return any(_match(rel, p) for p in names)


def owned_folder(rel: str) -> bool:
    """Whether ``rel`` is a folder a study creates (``FOLDERS``)."""
    return rel in FOLDERS
