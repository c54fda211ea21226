"""``design.json``: the exact, versioned round trip of a :class:`~jaxplat.design.Design`."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from .. import design as dmod
from ..design import Design
from ..errors import ConfigError, DesignError
from ..structure.validity import check_platform
from .files import strict_json, write_text
from .runfiles import read_json

__all__ = ["DESIGN_SCHEMA_VERSION", "design_to_dict", "design_from_dict", "save_design", "load_design"]

DESIGN_SCHEMA_VERSION = 1
#: Largest ``design.json`` read (one is about 10 kB).
MAX_DESIGN_BYTES = 4 << 20


def _is_static(f) -> bool:
    return bool(f.metadata.get("static", False))


def design_to_dict(design) -> dict:
    """Every leaf of a :class:`jaxplat.design.Design` as nested lists, plus its static fields.

    Layout: ``{"schema_version": 1, "n_sub": int, "aluminium": {"E": ..., ...}, ...,
    "piezo": {..., "beams": [5, 6, 7, 8, 13, 14, 15, 16]}}``.  Floats are written
    with Python's shortest round-trip repr, so :func:`design_from_dict` restores
    float64 leaves exactly.
    """
    out: dict = {"schema_version": DESIGN_SCHEMA_VERSION}
    for f in dataclasses.fields(design):
        v = getattr(design, f.name)
        if _is_static(f):
            out[f.name] = int(v) if isinstance(v, (int, np.integer)) else v
            continue
        sub = {}
        for g in dataclasses.fields(v):
            x = getattr(v, g.name)
            if _is_static(g):
                sub[g.name] = [int(t) for t in x] if isinstance(x, (tuple, list)) else x
            else:
                sub[g.name] = np.asarray(x, dtype=np.float64).tolist()
        out[f.name] = sub
    return out


def design_from_dict(d: dict, dtype=None):
    """Inverse of :func:`design_to_dict`; checks the result like a configuration
    (:func:`jaxplat.structure.validity.check_platform`).

    Args:
        d: the dict.
        dtype: leaf dtype (default: JAX's default float; float64 needs ``jax_enable_x64``).

    Raises:
        ValueError: missing or unknown keys, wrong shapes or values.
    """
    import jax.numpy as jnp

    if not isinstance(d, dict):
        raise ConfigError(f"design dict: expected a dict, got {type(d).__name__}")
    ver = d.get("schema_version", DESIGN_SCHEMA_VERSION)
    if ver != DESIGN_SCHEMA_VERSION:
        raise ConfigError(f"design dict: unsupported schema_version {ver!r}")
    dt = dtype or jnp.zeros(()).dtype
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(Design)}
    unknown = set(d) - set(fields) - {"schema_version"}
    if unknown:
        raise ConfigError(f"design dict: unknown key(s) {sorted(unknown)}; valid: {sorted(fields)}")
    for name, f in fields.items():
        if name not in d:
            if _is_static(f):
                continue  # keep the default
            raise ConfigError(f"design dict: missing section {name!r}")
        v = d[name]
        if _is_static(f):
            if isinstance(f.default, str):
                if not isinstance(v, str):
                    raise ConfigError(f"design dict: {name} must be a string, got {v!r}")
                kwargs[name] = v
            else:
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ConfigError(f"design dict: {name} must be an integer, got {v!r}")
                kwargs[name] = v
            continue
        cls = f.type if isinstance(f.type, type) else _resolve_type(name)
        sub_fields = {g.name: g for g in dataclasses.fields(cls)}
        if not isinstance(v, dict):
            raise ConfigError(f"design dict: {name!r} must be an object, got {type(v).__name__}")
        unknown = set(v) - set(sub_fields)
        if unknown:
            raise ConfigError(f"design dict: unknown key(s) {sorted(unknown)} in {name!r}; "
                             f"valid: {sorted(sub_fields)}")
        sub = {}
        for g_name, g in sub_fields.items():
            if g_name not in v:
                if _is_static(g):
                    continue
                if (name, g_name) == ("sections", "shear_coef"):  # design.json written before it existed
                    sub[g_name] = jnp.full(dmod.N_ELEMENTS, dmod.RECTANGLE_SHEAR_COEF, dtype=dt)
                    continue
                if g.default is not dataclasses.MISSING:  # a leaf added later, with its default
                    sub[g_name] = jnp.asarray(g.default, dtype=dt)
                    continue
                raise ConfigError(f"design dict: missing key {name}.{g_name}")
            x = v[g_name]
            if _is_static(g):
                if isinstance(g.default, str):
                    if not isinstance(x, str):
                        raise ConfigError(f"design dict: {name}.{g_name} must be a string, got {x!r}")
                    sub[g_name] = x
                else:
                    if not isinstance(x, list) or not all(isinstance(t, int) and not isinstance(t, bool) for t in x):
                        raise ConfigError(f"design dict: {name}.{g_name} must be a list of integers, got {x!r}")
                    sub[g_name] = tuple(x)
            else:
                try:
                    sub[g_name] = jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dt)
                except (TypeError, ValueError):
                    raise ConfigError(f"design dict: {name}.{g_name} is not a numeric array: {x!r}") from None
        kwargs[name] = cls(**sub)
    try:
        return check_platform(Design(**kwargs))
    except DesignError as e:
        raise ConfigError(f"design dict: {e}") from None


def _resolve_type(name: str):
    return {"aluminium": dmod.Aluminium, "pzt": dmod.PZT, "geometry": dmod.Geometry,
            "sections": dmod.Sections, "piezo": dmod.PiezoLayout, "rwa": dmod.RWA,
            "damping": dmod.Damping}[name]


def save_design(design, path) -> Path:
    """Write ``design.json`` (:func:`design_to_dict`)."""
    return write_text(path, json.dumps(strict_json(design_to_dict(design), name="design"), indent=1, allow_nan=False) + "\n")


def load_design(path, dtype=None):
    """Read a ``design.json`` written by :func:`save_design`, checked like a configuration
    (:func:`jaxplat.io.runfiles.read_json`, :func:`design_from_dict`).

    Raises:
        ConfigError: naming the file, the key and the value.
    """
    path = Path(path)
    d = read_json(path, max_bytes=MAX_DESIGN_BYTES)
    try:
        return design_from_dict(d, dtype)
    except ValueError as e:
        raise ConfigError(f"{path}: {e}") from None
