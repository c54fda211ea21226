"""Configuration keys as values: :class:`Field` and the keys every experiment shares.

A schema is a plain ``dict`` from a dotted key (``"design.piezo.thickness"``) to a
:class:`Field`.  :data:`BASE` holds the sections every experiment has; each study
adds its own section (:mod:`jaxplat.app.studies.fields`), and
:func:`jaxplat.app.config.schema_for` combines them by experiment kind.  Nothing is
registered at import time: what a configuration accepts depends only on its kind.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

from ..errors import ConfigError

__all__ = ["Field", "BASE", "KINDS", "pos", "nonneg", "finite", "frac", "MAX_INT", "format_value", "bad_value",
           "as_array", "as_list", "check_value", "list_depth"]

#: The built-in experiment kinds (``experiment.kind``; ``jaxplat run NAME``).
KINDS = ("paper", "optimize", "montecarlo", "rwa", "controllers", "robust")

#: Upper bound of every integer key without a tighter one (counts, seeds): keeps every
#: value inside int64 and far below what fits in memory.
MAX_INT = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class Field:
    """One valid configuration key.

    Attributes:
        kind: ``"float"``, ``"int"``, ``"bool"``, ``"str"``, ``"choice"``, ``"array"``
            (a float array of ``shape``; scalars and nested lists broadcast to it) or
            ``"list"`` (a flat list of numbers of any length; a number is a list of one).
        default: default value; ``None`` for design leaves means "from ``paper_design``"
            and otherwise "no default" (the key is then absent from the resolved config).
        shape: leaf shape for ``kind == "array"``.
        lo, hi: inclusive bounds (None: unbounded); ``lo_open``/``hi_open`` make them strict.
        auto: the string ``"auto"`` is also accepted.
        choices: allowed strings for ``kind == "choice"``.
        unit: SI unit for messages and docs.
        doc: one-line description.
    """

    kind: str
    default: Any = None
    shape: tuple | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    auto: bool = False
    choices: tuple = ()
    unit: str = ""
    doc: str = ""

    def describe(self) -> str:
        """Short human description of the accepted values, for error messages."""
        if self.kind == "choice":
            return "one of " + ", ".join(f'"{c}"' for c in self.choices)
        base = {"float": "a number", "int": "an integer", "bool": "true or false",
                "str": "a string", "array": "a number or a list of numbers",
                "list": "a list of numbers"}[self.kind]
        if self.kind == "array":
            base = (f"a number or a nested list broadcastable to shape {self.shape}"
                    if self.shape else "a number")
        if self.unit:
            base += f" ({self.unit})"
        if self.auto:
            base += ' or "auto"'
        return base

    def range_text(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        return " and ".join(parts)


def pos(unit="", doc="", shape=None):
    return Field("array", None, shape=shape or (), lo=0.0, lo_open=True, unit=unit, doc=doc)


def nonneg(unit="", doc="", shape=None):
    return Field("array", None, shape=shape or (), lo=0.0, unit=unit, doc=doc)


def finite(unit="", doc="", shape=None):
    return Field("array", None, shape=shape or (), unit=unit, doc=doc)


def frac(doc="", shape=(8,)):
    return Field("array", None, shape=shape, lo=0.0, hi=1.0, unit="fraction of beam length", doc=doc)


#: The keys every experiment accepts (each study adds its own section: jaxplat.app.studies.fields).
BASE: dict[str, Field] = {
    # -- experiment
    "experiment.kind": Field("choice", "paper", choices=KINDS, doc="which study runs the experiment"),
    "experiment.name": Field("str", None, doc="name recorded in the output (default: the file's stem)"),
    "experiment.seed": Field("int", 0, lo=0, hi=MAX_INT, doc="master random seed of the experiment"),
    # -- design
    "design.n_sub": Field("int", 1, lo=1, hi=64, doc="finite elements per beam (1 = the paper's 20-element mesh)"),
    "design.beam_theory": Field("choice", "timoshenko", choices=("euler_bernoulli", "timoshenko"),
                                doc="beam element: Euler-Bernoulli (the paper's) or Timoshenko (shear, rotary "
                                    "inertia); each has its own Table 3 calibration (docs/model.md)"),
    "design.aluminium.E": pos("Pa", "aluminium Young's modulus (Table 2: 73.1e9)"),
    "design.aluminium.G": pos("Pa", "aluminium shear modulus (Table 2: 30e9)"),
    "design.aluminium.rho": pos("kg/m^3", "aluminium density (Table 2: 2790)"),
    "design.pzt.E": pos("Pa", "PZT Young's modulus (Table 2: 109.9e9)"),
    "design.pzt.G": pos("Pa", "PZT shear modulus (not in the paper; E / 2.62)"),
    "design.pzt.rho": pos("kg/m^3", "PZT density (Table 2: 7800)"),
    "design.pzt.d31": finite("m/V", "PZT strain coefficient d31 (Table 2: 320e-12)"),
    "design.geometry.radius": pos("m", "distance of each folded beam's top from the axis", (4,)),
    "design.geometry.rwa_height": nonneg("m", "height of the RWA centroid above the beam tops"),
    "design.geometry.fold_angle": finite("rad", "direction of the first horizontal segment from radial", (4,)),
    "design.geometry.vertical_lengths": pos("m", "top, middle, bottom vertical segment lengths", (4, 3)),
    "design.geometry.horizontal_lengths": pos("m", "first and second horizontal (piezo) segment lengths", (4, 2)),
    "design.sections.width": pos("m", "strip width of each of the 20 beams", (20,)),
    "design.sections.thickness": pos("m", "aluminium thickness of each of the 20 beams", (20,)),
    "design.sections.shear_coef": pos("", "Timoshenko shear coefficient k of each of the 20 sections (5/6)", (20,)),
    "design.piezo.thickness": pos("m", "PZT layer thickness of each of the 8 pairs", (8,)),
    "design.piezo.start": frac("start of each PZT patch"),
    "design.piezo.extent": frac("length of each PZT patch (start + extent <= 1)"),
    "design.piezo.gc": pos("V/(C/s)", "sensor signal-conditioning gain G_c"),
    "design.piezo.layout": Field("choice", "opposite_face",
                                 choices=("opposite_face", "same_face_split", "bimorph_differential"),
                                 doc="transducer layout (docs/realistic_loop.md)"),
    "design.piezo.split": Field("array", None, shape=(), lo=0.0, hi=1.0, lo_open=True, hi_open=True,
                                doc="sensor share of the strip width in the split layouts"),
    "design.rwa.mass": pos("kg", "RWA mass lumped at node 1 (paper: 10)"),
    "design.rwa.inertia": pos("kg m^2", "RWA inertia Ixx, Iyy, Izz (paper: 0.04, 0.04, 0.08)", (3,)),
    "design.damping.stiffness_coef": nonneg("s", "Rayleigh coefficient on K (paper's matrices: 2e-4)"),
    "design.damping.mass_coef": nonneg("1/s", "Rayleigh coefficient on M"),
    "design.damping.model": Field("choice", "rayleigh", choices=("rayleigh", "modal"),
                                  doc="damping model: the paper's Rayleigh, or one modal ratio"),
    "design.damping.modal_zeta": Field("array", None, shape=(), lo=0.0, hi=1.0, lo_open=True, hi_open=True,
                                       doc="modal damping ratio of every mode (model = modal)"),
    # -- controller
    "controller.tau": Field("float", "auto", lo=1e-9, auto=True, unit="s",
                            doc="output sampling period tau (>= 1 ns: shorter periods leave exp(A tau) within "
                                "1e-5 of I for this structure and the sampled-data algebra loses its digits)"),
    "controller.N": Field("int", "auto", lo=1, hi=64, auto=True, doc="sub-intervals per tau (>= controllability index)"),
    "controller.Q": Field("float", 1e12, lo=0.0, lo_open=True, doc="state weight: Q = value * I (paper: 1e12)"),
    "controller.R": Field("float", 0.5, lo=0.0, lo_open=True, doc="input weight: R = value * I (paper: 0.5)"),
    "controller.steps": Field("int", 300, lo=0, hi=1_000_000, doc="gradient steps of the POF design"),
    "controller.learning_rate": Field("float", 0.02, lo=0.0, lo_open=True, doc="learning rate of the POF design"),
    "controller.n_modes": Field("int", 6, lo=1, hi=200, doc="retained modes of the reduced plant"),
    "controller.samples_per_period": Field("float", 40.0, lo=2.0, lo_open=True, hi=1e4,
                                           doc='tau = "auto": output samples per period of the fastest retained mode'),
    "controller.voltage_limit": Field("float", 50.0, lo=0.0, lo_open=True, unit="V",
                                      doc="actuator voltage limit (paper: 50 V)"),
    # -- disturbance
    "disturbance.rms": Field("float", 1.0, lo=0.0, lo_open=True, unit="N", doc="RMS of each white-noise force at node 1"),
    "disturbance.f_max": Field("float", 1000.0, lo=0.0, lo_open=True, hi=1e6, unit="Hz", doc="band edge of the white noise"),
    "disturbance.duration": Field("float", 1.0, lo=0.0, lo_open=True, hi=100.0, unit="s", doc="simulated time"),
    "disturbance.seed": Field("int", 0, lo=0, hi=MAX_INT, doc="seed of the disturbance realisation"),
    # -- launch
    "launch.lock": Field("bool", "auto", auto=True,
                         doc="launch lock: true: the quasi-static launch load goes through a lock and the flexures "
                             "and PZT layers carry none of it (the launch deflection and stress constraints hold by "
                             "construction); false: the flexures carry load_factor g; auto: true for robust (the "
                             "co-design), false for optimize (docs/robust.md, Launch)"),
    # -- output
    "output.plots": Field("bool", True, doc="write PNG figures"),
    "output.dpi": Field("int", 120, lo=10, hi=1200, doc="resolution of the PNG figures"),
}


# --------------------------------------------------------------------------- formatting
def format_value(v, limit: int = 60) -> str:
    """A value as TOML-like text for messages."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = json.dumps(v)
    elif isinstance(v, float):
        s = "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    elif isinstance(v, (list, tuple)):
        s = "[" + ", ".join(format_value(x, limit) for x in v) + "]"
    elif isinstance(v, dict):
        s = "{" + ", ".join(f"{k} = {format_value(x, limit)}" for k, x in v.items()) + "}"
    else:
        s = str(v)
    if len(s) > limit:
        s = s[: limit - 3] + "..."
    return s


def bad_value(source, key, value, problem) -> ConfigError:
    return ConfigError(f"{source}: {key} = {format_value(value)}: {problem}")


# --------------------------------------------------------------------------- value checks
def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_range(fld: Field, x) -> str | None:
    # x may be a Python int of any size: int/float comparisons are exact, never overflow
    if fld.lo is not None and (x < fld.lo or (fld.lo_open and x == fld.lo)):
        return f"must be {fld.range_text()}"
    if fld.hi is not None and (x > fld.hi or (fld.hi_open and x == fld.hi)):
        return f"must be {fld.range_text()}"
    return None


def _too_large(x) -> bool:
    """An integer that no float64 can hold (``float(x)`` would raise OverflowError)."""
    if isinstance(x, int) and not isinstance(x, bool):
        try:
            float(x)
        except OverflowError:
            return True
    return False


def _numeric_leaves(v):
    if isinstance(v, list):
        for x in v:
            yield from _numeric_leaves(x)
    else:
        yield v


def list_depth(v, limit: int = 8) -> int:
    """Nesting depth of a list value, counted iteratively (stops past ``limit``)."""
    depth, level = 0, [v]
    while depth <= limit and any(isinstance(y, list) for y in level):
        level = [x for y in level if isinstance(y, list) for x in y]
        depth += 1
    return depth


def as_array(fld: Field, key: str, value, source) -> np.ndarray:
    """Validate an array leaf and return it broadcast to the field's shape."""
    if isinstance(value, (dict,)):
        raise bad_value(source, key, value, f"expected {fld.describe()}, got a table")
    ndim = len(fld.shape or ())
    if isinstance(value, list) and list_depth(value) > max(ndim, 1):
        raise ConfigError(f"{source}: {key}: lists nested more deeply than the value's {ndim} dimension(s) "
                          f"(expected {fld.describe()})")
    for x in _numeric_leaves(value):
        if not _is_number(x):
            raise bad_value(source, key, value, f"expected {fld.describe()}, found {type(x).__name__} {format_value(x)}")
        if _too_large(x):
            raise bad_value(source, key, value, "an integer too large for a float (at most about 1.8e308)")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except ValueError:
        raise bad_value(source, key, value, "ragged nested list (rows of different lengths)") from None
    shape = tuple(fld.shape or ())
    try:
        out = np.broadcast_to(arr, shape)
    except ValueError:
        hint = ""
        if len(shape) == 2:
            hint = f", e.g. a number, a list of {shape[1]} or a {shape[0]} x {shape[1]} list"
        elif len(shape) == 1:
            hint = f", e.g. a number or a list of {shape[0]}"
        raise bad_value(source, key, value, f"wrong shape {arr.shape}: expected shape {shape} "
                                       f"(or broadcastable to it{hint})") from None
    if not np.all(np.isfinite(out)):
        raise bad_value(source, key, value, "must be finite (no nan or inf)")
    for x in out.ravel():
        msg = _check_range(fld, float(x))
        if msg:
            where = f" (entry {format_value(float(x))})" if isinstance(value, list) else ""
            raise bad_value(source, key, value, msg + where)
    return np.array(out)


def _check_number(fld: Field, key: str, value, x, source, found: bool = False) -> None:
    """``x`` (``value`` itself or one of its entries) is a finite number, representable as a float;
    ``found`` names the wrong type found."""
    if not _is_number(x):
        raise bad_value(source, key, value, f"expected {fld.describe()}"
                        + (f", found {type(x).__name__} {format_value(x)}" if found else ""))
    if _too_large(x):
        raise bad_value(source, key, value, "an integer too large for a float (at most about 1.8e308)")
    if not math.isfinite(x):
        raise bad_value(source, key, value, "must be finite (no nan or inf)")


def as_list(fld: Field, key: str, value, source) -> list:
    """Validate a ``"list"`` leaf: a flat list of finite numbers in range (a number: a list of one)."""
    items = value if isinstance(value, list) else [value]
    for x in items:
        if isinstance(x, list):
            raise bad_value(source, key, value, f"expected {fld.describe()} (flat, not nested)")
        _check_number(fld, key, value, x, source, found=True)
        msg = _check_range(fld, float(x))
        if msg:
            raise bad_value(source, key, value, msg + (f" (entry {format_value(x)})" if isinstance(value, list) else ""))
    return [float(x) for x in items]


def check_value(fld: Field, key: str, value, source):
    if isinstance(value, dict):
        raise bad_value(source, key, value, f"expected {fld.describe()}, got a table")
    if fld.auto and value == "auto":
        return value
    kind = fld.kind
    if kind == "array":
        return as_array(fld, key, value, source)
    if kind == "list":
        return as_list(fld, key, value, source)
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad_value(source, key, value, f"expected {fld.describe()}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad_value(source, key, value, f"expected {fld.describe()}")
        return value
    if kind == "choice":
        if value not in fld.choices:
            raise bad_value(source, key, value, f"expected {fld.describe()}")
        return value
    if kind == "int":
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise bad_value(source, key, value, f"expected {fld.describe()}")
        if fld.hi is None and abs(value) > MAX_INT:
            raise bad_value(source, key, value, f"must be <= {MAX_INT}")
    elif kind == "float":
        _check_number(fld, key, value, value, source)
    else:  # pragma: no cover - schema error
        raise ValueError(f"schema: unknown field kind {kind!r} for {key}")
    msg = _check_range(fld, value)
    if msg:
        raise bad_value(source, key, value, msg)
    return value
