"""Experiment configurations in TOML: schema, loading, ``--set`` overrides, validation.

A configuration is a nested ``dict`` as read from a TOML file.  Every valid key is
described by the schema of the configuration's experiment kind,
:func:`schema_for` ``(kind) = BASE | jaxplat.app.studies.fields.FIELDS[kind]``: a flat
``dict`` from the dotted key (``"design.piezo.thickness"``) to a
:class:`~jaxplat.app.schema.Field` (type, shape, range, default, unit, documentation).
Sections are the dotted prefixes of the keys.  Anything not in the schema is an error
that suggests the closest valid key.  The schema is a value: nothing is registered at
import time, so what a configuration accepts depends only on its ``experiment.kind``
(a paper run's ``config.json`` holds only the paper's sections).  Old spellings that
are still accepted: ``optimize.voltage_limit`` (now ``controller.voltage_limit``).

Sections (all optional; defaults in brackets):

``[experiment]``
    ``kind`` ("paper" | "optimize" | "montecarlo" | "rwa") ["paper"], ``name`` (str)
    [the file's stem], ``seed`` (int >= 0) [0].
``[design]``
    ``n_sub`` (int, 1..64) [1], and one sub-table per :class:`jaxplat.design.Design`
    part: ``[design.aluminium]`` E, G, rho; ``[design.pzt]`` E, G, rho, d31;
    ``[design.geometry]`` radius (4), rwa_height, fold_angle (4),
    vertical_lengths (4, 3), horizontal_lengths (4, 2); ``[design.sections]``
    width (20), thickness (20); ``[design.piezo]`` thickness (8), start (8),
    extent (8), gc; ``[design.rwa]`` mass, inertia (3); ``[design.damping]``
    stiffness_coef, mass_coef.  A design leaf that is not given keeps the value
    of :func:`jaxplat.design.paper_design`.  Values are a scalar (broadcast to
    the leaf's shape), or nested lists that broadcast to it by NumPy rules
    (``vertical_lengths = [top, middle, bottom]`` applies to all four folded
    beams; a 4 x 3 list gives each its own).
``[controller]``
    ``tau`` (s, > 0, or "auto") ["auto"], ``N`` (int >= 1 or "auto") ["auto"],
    ``Q`` (weight of Q = Q * I, > 0) [1e12], ``R`` (> 0) [0.5], ``steps``
    (int >= 0) [300], ``learning_rate`` (> 0) [0.02], ``n_modes`` (int >= 1) [6],
    ``samples_per_period`` (> 2; used when tau = "auto") [40.0], ``voltage_limit`` (V, > 0) [50.0].
``[disturbance]``
    ``rms`` (N, >= 0) [1.0], ``f_max`` (Hz, > 0) [1000.0], ``duration`` (s, > 0)
    [1.0], ``seed`` (int >= 0) [0].
``[output]``
    ``plots`` (bool) [true], ``dpi`` (int, 10..1200) [120].

Errors are :class:`ConfigError` (a ``ValueError``) with one line naming the
source (file or ``--set``), the dotted key and the bad value, e.g.
``paper.toml: unknown key 'design.piezo.thicknes' (did you mean 'design.piezo.thickness'?)``.

Nothing here enables float64; :func:`design_from_config` builds leaves in JAX's
default float dtype.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import re
import stat
from importlib import resources
from pathlib import Path

import numpy as np

try:  # Python >= 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    try:
        import tomli as _toml  # type: ignore[no-redef]
    except ModuleNotFoundError:
        _toml = None

from ..errors import ConfigError, DesignError
from ..runtime.provenance import run_metadata  # noqa: F401 - re-exported (public since 0.1)
from .schema import (  # noqa: F401
    BASE,
    KINDS,
    Field,
    as_array,
    as_list,
    bad_value,
    check_value,
    format_value,
    list_depth,
)
from .studies.fields import ALIASES, CROSS_CHECKS
from .studies.fields import FIELDS as STUDY_FIELDS

__all__ = [
    "run_metadata",
    "ConfigError",
    "Field",
    "BASE",
    "KINDS",
    "schema_for",
    "kind_of",
    "sections",
    "load_config",
    "parse_config",
    "apply_overrides",
    "parse_override",
    "validate_config",
    "resolved_config",
    "design_from_config",
    "get",
    "schema_table",
]



def schema_for(kind: str) -> dict[str, Field]:
    """The schema of an experiment kind: ``BASE | jaxplat.app.studies.fields.FIELDS[kind]`` (a new dict)."""
    if kind not in STUDY_FIELDS:
        raise ConfigError(f"experiment.kind = {format_value(kind)}: expected one of {', '.join(KINDS)}")
    return {**BASE, **STUDY_FIELDS[kind]}


def kind_of(cfg: dict, source: str = "<config>") -> str:
    """The experiment kind a configuration names (``"paper"`` when it names none)."""
    exp = cfg.get("experiment", {}) if isinstance(cfg, dict) else {}
    kind = exp.get("kind", BASE["experiment.kind"].default) if isinstance(exp, dict) else None
    if not isinstance(kind, str) or kind not in STUDY_FIELDS:
        raise ConfigError(f"{source}: experiment.kind = {format_value(kind)}: expected one of "
                          + ", ".join(f'"{k}"' for k in KINDS))
    return kind


_DESIGN_PREFIX = "design."


def sections(schema: dict | None = None) -> set:
    """All section names (dotted prefixes of the keys) of ``schema`` (default: every kind's)."""
    keys = schema if schema is not None else {k for kd in KINDS for k in schema_for(kd)}
    out = set()
    for key in keys:
        parts = key.split(".")
        for i in range(1, len(parts)):
            out.add(".".join(parts[:i]))
    return out


def _suggest(key: str, schema: dict) -> str:
    """' (did you mean 'x'?)' for the closest valid key or section, else a hint."""
    other = [kd for kd in KINDS if key in schema_for(kd) or key in sections(schema_for(kd))]
    if other:
        return (f" (it belongs to experiment kind {', '.join(repr(k) for k in other)}: set experiment.kind, "
                f"or run that experiment)")
    candidates = sorted(schema) + sorted(sections(schema))
    last = key.rsplit(".", 1)[-1]
    same_leaf = [k for k in schema if k.rsplit(".", 1)[-1] == last]
    if len(same_leaf) == 1:
        return f" (did you mean '{same_leaf[0]}'?)"
    close = difflib.get_close_matches(key, candidates, n=1, cutoff=0.6)
    if close:
        return f" (did you mean '{close[0]}'?)"
    parent = key.rsplit(".", 1)[0] if "." in key else ""
    if parent in sections(schema):
        names = sorted({k[len(parent) + 1:].split(".")[0] for k in schema if k.startswith(parent + ".")})
        return f" (valid keys in [{parent}]: {', '.join(names)})"
    tops = sorted({k.split(".")[0] for k in schema})
    return f" (valid sections: {', '.join(tops)})"


def _flatten(cfg: dict, source: str, schema: dict | None = None, prefix: str = "", aliases=None) -> dict:
    """Dotted-key view of a nested config, checking unknown keys and table/leaf mismatches.

    Old spellings (:data:`jaxplat.app.studies.fields.ALIASES`) are mapped to their new keys.
    """
    if not isinstance(cfg, dict):
        raise ConfigError(f"{source}: the configuration must be a table, got {type(cfg).__name__}")
    if schema is None:
        kind = kind_of(cfg, source)
        schema, aliases = schema_for(kind), ALIASES.get(kind, {})
    aliases = aliases or {}
    secs = sections(schema) | sections(aliases)
    flat = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if key in aliases:
            new = aliases[key]
            if new in flat and flat[new] != v:
                raise ConfigError(f"{source}: {key} = {format_value(v)} is the old spelling of {new}, "
                                  f"which is also given ({format_value(flat[new])}): give one")
            flat[new] = v
        elif key in schema:
            if key in flat and flat[key] != v:
                old = [a for a, n in aliases.items() if n == key]
                raise ConfigError(f"{source}: {key} = {format_value(v)}: also given as {old[0] if old else key} = "
                                  f"{format_value(flat[key])}: give one")
            flat[key] = v
        elif key in secs:
            if not isinstance(v, dict):
                raise ConfigError(f"{source}: {key} = {format_value(v)}: '{key}' is a section; "
                                  f"expected a table [{key}]")
            for k2, v2 in _flatten(v, source, schema, key + ".", aliases).items():
                if k2 in flat and flat[k2] != v2:
                    old = [a for a, n in aliases.items() if n == k2]
                    raise ConfigError(f"{source}: {k2} = {format_value(v2)} is also given as "
                                      f"{old[0] if old else k2} = {format_value(flat[k2])}: give one")
                flat[k2] = v2
        else:
            raise ConfigError(f"{source}: unknown key '{key}'{_suggest(key, schema)}")
    return flat


def validate_config(cfg: dict, source: str = "<config>") -> dict:
    """Check every key and value of ``cfg`` and the design they describe.

    Returns:
        ``cfg`` unchanged.

    Raises:
        ConfigError: the first problem found, as one line naming ``source``, the key
            and the value.
    """
    kind = kind_of(cfg, source)
    schema = schema_for(kind)
    flat = _flatten(cfg, source)
    for key, value in flat.items():
        check_value(schema[key], key, value, source)
    check = CROSS_CHECKS.get(kind)
    if check is not None:
        msg = check(lambda k: flat.get(k, schema[k].default))
        if msg:
            raise ConfigError(f"{source}: {msg}")
    if any(k.startswith(_DESIGN_PREFIX) for k in flat):
        design_from_config(cfg, source, _checked=True)
    return cfg


# --------------------------------------------------------------------------- loading
def parse_config(text: str, source: str = "<string>") -> dict:
    """Parse TOML text and validate it."""
    if _toml is None:  # pragma: no cover
        raise ConfigError(f"{source}: reading TOML needs Python >= 3.11 (tomllib) or the 'tomli' package")
    try:
        cfg = _toml.loads(text)
    except _toml.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not a valid TOML file: {str(e).splitlines()[0]}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not a valid configuration: nested too deeply") from None
    except ValueError as e:  # e.g. an integer of 5000 digits
        raise ConfigError(f"{source}: not a valid configuration: {str(e).split(';')[0]}") from None
    return validate_config(cfg, source)


def _builtin_text(name: str) -> str:
    return resources.files("jaxplat.app").joinpath("experiments", f"{name}.toml").read_text(encoding="utf-8")


def load_config(name_or_path) -> dict:
    """Load and validate an experiment configuration.

    Args:
        name_or_path: a built-in experiment name (``"paper"``, ``"optimize"``,
            ``"montecarlo"``, ``"rwa"``: ``jaxplat/app/experiments/NAME.toml``), or the
            path of a TOML file (or of a ``config.json`` written by ``jaxplat run``).

    Returns:
        The configuration as a nested dict (only the keys given, plus
        ``experiment.name`` = the file's stem when the file does not name itself).

    Raises:
        ConfigError: missing file, unreadable or invalid TOML, or an invalid key/value.
    """
    spec = str(name_or_path)
    path = Path(spec)
    stem = path.stem if path.suffix in (".toml", ".json") else path.name
    if not path.is_file() and path.parent == Path(".") and path.suffix == "" and stem in KINDS:
        source = f"{stem}.toml"
        cfg = parse_config(_builtin_text(stem), source)
    else:
        source = spec
        raw = _read_config_file(path, spec)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(f"{spec}: not a valid TOML file: not UTF-8 text") from None
        if path.suffix == ".json":
            try:
                cfg = json.loads(text, object_pairs_hook=_json_object(spec), parse_constant=_json_constant(spec))
            except json.JSONDecodeError as e:
                raise ConfigError(f"{spec}: not a valid JSON file: {e}") from None
            except RecursionError:
                raise ConfigError(f"{spec}: not a valid configuration: nested too deeply") from None
            except ConfigError:
                raise
            except ValueError as e:  # e.g. an integer of 5000 digits
                raise ConfigError(f"{spec}: not a valid configuration: {str(e).split(';')[0]}") from None
            validate_config(cfg, source)
        else:
            cfg = parse_config(text, source)
    cfg.setdefault("experiment", {})
    if isinstance(cfg["experiment"], dict):
        cfg["experiment"].setdefault("name", stem)
    return cfg


#: Largest configuration file read (a TOML or JSON configuration is a few kB).
MAX_CONFIG_BYTES = 16 << 20


def _read_config_file(path: Path, spec: str) -> bytes:
    """The bytes of a configuration file: a regular file of at most :data:`MAX_CONFIG_BYTES`
    (a device, a FIFO or a socket would never end, or never start)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        builtins = ", ".join(KINDS)
        hint = (f"; the built-in experiment is named {path.stem!r}, without {path.suffix}"
                if path.stem in KINDS else "")
        raise ConfigError(f"{spec}: no such file (and not a built-in experiment: {builtins}){hint}") from None
    except OSError as e:
        raise ConfigError(f"{spec}: cannot read: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{spec}: is a directory, expected a TOML file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise ConfigError(f"{spec}: is {kind}, expected a TOML file (a regular file)")
    if st.st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{spec}: {st.st_size} bytes is too large for a configuration file (at most "
                          f"{MAX_CONFIG_BYTES >> 20} MiB)")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{spec}: cannot read: {e.strerror or e}") from None
    if len(raw) > MAX_CONFIG_BYTES:  # grew while being read
        raise ConfigError(f"{spec}: too large for a configuration file (at most {MAX_CONFIG_BYTES >> 20} MiB)")
    return raw


def _json_object(spec: str):
    """``object_pairs_hook`` refusing duplicate keys (TOML refuses them; JSON would keep the last)."""

    def hook(pairs):
        out = {}
        for k, v in pairs:
            if k in out:
                raise ConfigError(f"{spec}: not a valid configuration: key {k!r} is given twice in one object")
            out[k] = v
        return out

    return hook


def _json_constant(spec: str):
    """``parse_constant`` refusing ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON)."""

    def refuse(name):
        raise ConfigError(f"{spec}: not a valid JSON file: {name} is not a JSON value")

    return refuse


_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*(\.[A-Za-z_][A-Za-z0-9_\-]*)*$")
_BARE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-/]*$")


def parse_override(text: str, source: str = "--set"):
    """Parse one ``KEY=VALUE`` override; VALUE is a TOML value (a bare word is a string).

    Returns:
        ``(dotted_key, value)``.
    """
    if "=" not in text:
        raise ConfigError(f"{source} {text!r}: expected KEY=VALUE, e.g. design.piezo.thickness=0.0012")
    key, _, val = text.partition("=")
    key, val = key.strip(), val.strip()
    if not _KEY_RE.match(key):
        raise ConfigError(f"{source} {text!r}: bad key {key!r}; expected a dotted key such as design.piezo.thickness")
    if val == "":
        raise ConfigError(f"{source} {text!r}: missing value after '='")
    if any(c in val for c in "\n\r\x00"):
        raise ConfigError(f"{source} {text!r}: the value must be one line (one TOML value)")
    try:
        parsed = _toml.loads(f"v = {val}")
    except _toml.TOMLDecodeError as e:
        if _BARE_RE.match(val) and val not in ("true", "false", "nan", "inf"):
            parsed = {"v": val}
        else:
            raise ConfigError(f"{source} {text!r}: value is not a TOML value: {str(e).splitlines()[0]}") from None
    except RecursionError:
        raise ConfigError(f"{source} {key}: value nested too deeply") from None
    except ValueError as e:  # e.g. an integer of 5000 digits
        raise ConfigError(f"{source} {key}: not a usable value ({str(e).split(';')[0]})") from None
    if set(parsed) != {"v"}:
        raise ConfigError(f"{source} {key}: the value must be one TOML value, not more TOML")
    value = parsed["v"]
    return key, value


def apply_overrides(cfg: dict, overrides, source: str = "--set") -> dict:
    """Return a copy of ``cfg`` with ``KEY=VALUE`` overrides applied, validated.

    Args:
        cfg: a configuration (nested dict).
        overrides: iterable of strings such as ``"design.piezo.thickness=0.0012"`` or
            ``"controller.tau=auto"``.
        source: name used in error messages.
    """
    out = copy.deepcopy(cfg)
    for text in overrides or ():
        key, value = parse_override(text, source)
        if key == "experiment.kind":
            check_value(BASE[key], key, value, source)
        kind = value if key == "experiment.kind" else kind_of(out, "<config>")
        SCHEMA = schema_for(kind)  # noqa: N806
        aliases = ALIASES.get(kind, {})
        key = aliases.get(key, key)
        if key in sections(SCHEMA):
            raise ConfigError(f"{source}: '{key}' is a section, not a key; set one of its keys, "
                              f"e.g. {sorted(k for k in SCHEMA if k.startswith(key + '.'))[0]}=...")
        if key not in SCHEMA:
            raise ConfigError(f"{source}: unknown key '{key}'{_suggest(key, SCHEMA)}")
        old = [a for a, n in aliases.items() if n == key]
        for a in old:  # an override replaces the old spelling too
            parts_a = a.split(".")
            node_a = out
            for p_ in parts_a[:-1]:
                node_a = node_a.get(p_, {}) if isinstance(node_a, dict) else {}
            if isinstance(node_a, dict):
                node_a.pop(parts_a[-1], None)
        parts = key.split(".")
        node = out
        for i, p in enumerate(parts[:-1]):
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: {'.'.join(parts[:i + 1])} is not a table")
            node = nxt
        node[parts[-1]] = value
        check_value(SCHEMA[key], key, value, source)
    return validate_config(out, source)


def get(cfg: dict, key: str):
    """Value of a dotted key in ``cfg``, or its schema default (design leaves: None).

    Raises:
        KeyError: ``key`` is not a key of the configuration's experiment kind (a
            programming error, not a user's).
    """
    kind = kind_of(cfg)
    schema = schema_for(kind)
    key = ALIASES.get(kind, {}).get(key, key)
    if key not in schema:
        raise KeyError(f"{key!r} is not a configuration key of experiment kind {kind!r}")
    node = cfg
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            old = [a for a, n in ALIASES.get(kind, {}).items() if n == key]
            for a in old:
                v = _lookup(cfg, a)
                if v is not None:
                    return v
            return schema[key].default
        node = node[p]
    return node


def _lookup(cfg: dict, key: str):
    node = cfg
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


# --------------------------------------------------------------------------- design
def _design_leaf(design, dotted: str):
    obj = design
    for p in dotted.split("."):
        obj = getattr(obj, p)
    return obj


def _replace_leaf(design, dotted: str, value):
    parts = dotted.split(".")
    if len(parts) == 1:
        return dataclasses.replace(design, **{parts[0]: value})
    sub = getattr(design, parts[0])
    return dataclasses.replace(design, **{parts[0]: _replace_leaf(sub, ".".join(parts[1:]), value)})


def design_from_config(cfg: dict, source: str = "<config>", *, _checked: bool = False):
    """The :class:`jaxplat.design.Design` a configuration describes.

    Starts from ``paper_design(design.n_sub)`` and replaces every leaf the
    ``[design]`` section gives (broadcast to the leaf's shape), then runs
    :func:`jaxplat.structure.validity.check_platform`.

    Raises:
        ConfigError: invalid value, or a design ``check_platform`` rejects.
    """
    import jax.numpy as jnp

    from ..design import paper_design

    SCHEMA = schema_for(kind_of(cfg, source))  # noqa: N806
    flat = _flatten(cfg, source)
    if not _checked:
        for key, value in flat.items():
            check_value(SCHEMA[key], key, value, source)
    n_sub = flat.get("design.n_sub", SCHEMA["design.n_sub"].default)
    theory = flat.get("design.beam_theory", SCHEMA["design.beam_theory"].default)
    design = paper_design(int(n_sub), beam_theory=theory)
    for key, value in flat.items():
        if not key.startswith(_DESIGN_PREFIX) or key in ("design.n_sub", "design.beam_theory"):
            continue
        fld = SCHEMA[key]
        if fld.kind != "array":
            continue
        leaf_path = key[len(_DESIGN_PREFIX):]
        try:
            old = _design_leaf(design, leaf_path)
        except AttributeError:
            raise ConfigError(f"{source}: {key}: not a leaf of the Design") from None
        arr = as_array(fld, key, value, source)
        if tuple(np.shape(old)) != arr.shape:  # schema and design disagree: say so
            raise bad_value(source, key, value, f"the design's leaf has shape {tuple(np.shape(old))}")
        design = _replace_leaf(design, leaf_path, jnp.asarray(arr, dtype=jnp.asarray(old).dtype))
    for key, part, attr in (("design.piezo.layout", "piezo", "layout"), ("design.damping.model", "damping", "model")):
        if key in flat:  # static choices of a design part
            design = dataclasses.replace(design, **{part: dataclasses.replace(getattr(design, part),
                                                                               **{attr: flat[key]})})
    s = np.asarray(design.piezo.start, dtype=np.float64)
    end = s + np.asarray(design.piezo.extent, dtype=np.float64)
    if np.any(end > 1 + 1e-9):
        given = [float(f"{v:.6g}") for v in end]
        raise ConfigError(f"{source}: design.piezo.start + design.piezo.extent = {format_value(given)}: "
                          "must be <= 1 (each patch must end on its beam)")
    from ..structure.validity import check_platform

    try:
        check_platform(design)
    except DesignError as e:
        raise ConfigError(f"{source}: {e}") from None
    return design


def _to_jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def resolved_config(cfg: dict) -> dict:
    """The fully resolved configuration: every schema key, defaults filled in.

    Design leaves that the config does not give take the values of
    ``paper_design(n_sub)``; every design leaf is written at its full shape as
    nested lists.  The result is JSON-serialisable and is itself a valid config
    (``load_config`` reads it back from ``config.json``).
    """
    validate_config(cfg, "<config>")
    flat = _flatten(cfg, "<config>")
    design = design_from_config(cfg, "<config>", _checked=True)
    out: dict = {}
    for key, fld in schema_for(kind_of(cfg)).items():
        if key in flat:
            value = flat[key]
            if fld.kind == "array":
                value = as_array(fld, key, value, "<config>")
            elif fld.kind == "list":
                value = as_list(fld, key, value, "<config>")
        elif key.startswith(_DESIGN_PREFIX) and fld.kind == "array":
            value = np.asarray(_design_leaf(design, key[len(_DESIGN_PREFIX):]), dtype=np.float64)
        elif fld.default is not None:
            value = fld.default
        else:
            continue
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _to_jsonable(value)
    return out


def schema_table(kind: str | None = None) -> str:
    """The schema of ``kind`` (default: every kind's keys) as a plain-text table (key, type, range, default, doc)."""
    rows = []
    schema = schema_for(kind) if kind is not None else {k: f for kd in KINDS for k, f in schema_for(kd).items()}
    for key, f in schema.items():
        typ = f.kind + (str(f.shape) if f.kind == "array" and f.shape else "") + ("|auto" if f.auto else "")
        default = "paper_design" if (f.default is None and key.startswith(_DESIGN_PREFIX)) else format_value(f.default)
        rng = f.range_text() if f.kind != "choice" else "|".join(f.choices)
        rows.append((key, typ, rng, default, (f"[{f.unit}] " if f.unit else "") + f.doc))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:<{w[2]}}  {r[3]:<{w[3]}}  {r[4]}" for r in rows)
