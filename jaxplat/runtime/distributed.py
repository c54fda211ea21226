"""Joining a multi-process run (``jax.distributed``) and agreeing on values across it.

:func:`jaxplat.runtime.batching.run_batched` shards its samples over ``jax.devices()``, which
after :func:`join` holds every device of every process, and gathers the results on
every process (``multihost_utils.process_allgather``).  :func:`join` is the one place
that starts such a run: it checks the settings (one-line
:class:`~jaxplat.errors.ConfigError` naming the bad one), selects the CPU collectives
(``gloo``: cross-process collectives of CPU devices), optionally sets the number of
local CPU devices, and calls :func:`jax.distributed.initialize`.  Once joined,
:func:`agree` checks that every process runs the same command and configuration (one
line on every process naming what differs, before any sample is computed).

Like :func:`jaxplat.runtime.xla.configure` it is process-wide, so the library never
calls it itself: entry points (``jaxplat run montecarlo --coordinator ...``) and
library users call it **before the first JAX computation**.  Tested with two
processes on one host (``tests/test_distributed.py``); docs/montecarlo.md gives the
commands for a cluster.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import re
import socket
import threading

from ..errors import ConfigError, ProcessLost

__all__ = ["ProcessGroup", "process_group", "check_coordinator", "join", "agree", "same_on_every_process",
           "is_writer"]

#: Most CPU devices of one process, per CPU core of the machine (``--local-devices``): more
#: only multiply XLA's threads and programs (512 devices on 2 cores: 13 s for one pmap).
DEVICES_PER_CORE = 16
_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


@dataclasses.dataclass(frozen=True)
class ProcessGroup:
    """Settings of one process of a multi-process run.

    Attributes:
        host: coordinator host name or address (process 0 runs the coordinator there).
        port: coordinator port.
        num_processes: processes in the run.
        process_id: this process, ``0 .. num_processes - 1``.
        local_devices: CPU devices of this process (``None``: leave JAX's default).
        timeout_s: how long to wait for every process to join, s (``jaxplat run
            --join-timeout``; default 300).
    """

    host: str
    port: int
    num_processes: int
    process_id: int
    local_devices: int | None = None
    timeout_s: int = 300

    @property
    def coordinator(self) -> str:
        """``host:port`` (IPv6 hosts in brackets)."""
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def _name(prefix: str, param: str) -> str:
    if prefix == "--" and param == "timeout_s":
        return "--join-timeout"
    return f"--{param.replace('_', '-')}" if prefix == "--" else f"{prefix}{param}"


def _int(prefix: str, param: str, value, lo: int, hi: int) -> int:
    try:
        ok = not isinstance(value, bool) and float(value) == int(value)
        v = int(value)
    except (TypeError, ValueError):
        ok, v = False, None
    if not ok or not lo <= v <= hi:
        raise ConfigError(f"{_name(prefix, param)} {value!r}: must be an integer in {lo}..{hi}")
    return v


def max_local_devices() -> int:
    """The most CPU devices one process may ask for: :data:`DEVICES_PER_CORE` per core (at least 16)."""
    import os

    return max(16, DEVICES_PER_CORE * (os.cpu_count() or 1))


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return False


def _host(prefix: str, coordinator, host: str) -> str:
    """``host`` if it is an IP address or a valid DNS name (RFC 1123), else a ConfigError."""
    opt = _name(prefix, "coordinator")
    if _is_ip(host):
        return host
    if ":" in host:
        raise ConfigError(f"{opt} {coordinator!r}: {host!r} is neither a host name nor an IP address (an IPv6 "
                          "address goes in brackets: [addr]:PORT)")
    name = host[:-1] if host.endswith(".") else host
    if not name or len(name) > 253 or not all(_LABEL.match(p) for p in name.split(".")):
        raise ConfigError(f"{opt} {coordinator!r}: {host!r} is not a valid host name (letters, digits, '-' "
                          "and '.')")
    return host


def process_group(coordinator=None, num_processes=None, process_id=None, local_devices=None, *,
                  timeout_s=300, prefix: str = "") -> ProcessGroup | None:
    """Check the settings of a multi-process run.

    Args:
        coordinator: ``HOST:PORT`` of process 0 (``[v6addr]:PORT`` for IPv6).
        num_processes: number of processes (``>= 1``).
        process_id: this process (``0 .. num_processes - 1``).
        local_devices: CPU devices of this process (``None``: JAX's default).
        timeout_s: seconds to wait for every process to join.
        prefix: how errors name the settings: ``""`` (the parameter names) or ``"--"``
            (command-line options, ``--num-processes``).

    Returns:
        The :class:`ProcessGroup`, or ``None`` when none of ``coordinator``,
        ``num_processes``, ``process_id`` is given (a single-process run).

    Raises:
        ConfigError: a bad value, or only some of the three partner settings given.
    """
    given = {k: v for k, v in dict(coordinator=coordinator, num_processes=num_processes,
                                   process_id=process_id).items() if v is not None}
    ld_max = max_local_devices()
    if not given:
        if local_devices is not None:
            _int(prefix, "local_devices", local_devices, 1, ld_max)
        return None
    missing = [_name(prefix, k) for k in ("coordinator", "num_processes", "process_id") if k not in given]
    if missing:
        have = ", ".join(_name(prefix, k) for k in given)
        raise ConfigError(f"{have} given without {' and '.join(missing)}: a multi-process run needs all three")
    text = str(coordinator).strip()
    host, sep, port_s = text.rpartition(":")
    bracketed = host.startswith("[") and host.endswith("]")
    host = host[1:-1] if bracketed else host
    if not sep or not host:
        raise ConfigError(f"{_name(prefix, 'coordinator')} {coordinator!r}: must be HOST:PORT")
    if ":" in host and not bracketed and _is_ip(host):
        raise ConfigError(f"{_name(prefix, 'coordinator')} {coordinator!r}: an IPv6 address goes in brackets, "
                          "[addr]:PORT (without them the port is ambiguous)")
    host = _host(prefix, coordinator, host)
    if bracketed and ":" not in host:
        raise ConfigError(f"{_name(prefix, 'coordinator')} {coordinator!r}: brackets are only for IPv6 "
                          "addresses")
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"{_name(prefix, 'coordinator')} {coordinator!r}: port {port_s!r} is not an "
                          "integer") from None
    if not 1 <= port <= 65535:
        raise ConfigError(f"{_name(prefix, 'coordinator')} {coordinator!r}: port must be in 1..65535")
    n = _int(prefix, "num_processes", num_processes, 1, 65536)
    i = _int(prefix, "process_id", process_id, 0, 65535)
    if i >= n:
        raise ConfigError(f"{_name(prefix, 'process_id')} {process_id!r}: must be below "
                          f"{_name(prefix, 'num_processes')} ({n})")
    ld = None if local_devices is None else _int(prefix, "local_devices", local_devices, 1, ld_max)
    t = _int(prefix, "timeout_s", timeout_s, 1, 86400)
    return ProcessGroup(host, port, n, i, ld, t)


def check_coordinator(group: ProcessGroup, resolve_timeout_s: float = 10.0) -> None:
    """Check, before joining, that ``group``'s coordinator can work: its host name resolves
    (within ``resolve_timeout_s``), and on process 0 (which runs the coordinator) that its
    port can be listened on.

    Raises:
        ConfigError: naming ``--coordinator`` and the reason.
    """
    opt = f"--coordinator {group.coordinator}"
    found: list = []

    def resolve():
        try:
            found.append(socket.getaddrinfo(group.host, group.port, type=socket.SOCK_STREAM))
        except (OSError, UnicodeError) as e:
            found.append(e)

    t = threading.Thread(target=resolve, name="jaxplat-resolve", daemon=True)
    t.start()
    t.join(resolve_timeout_s)
    if not found:
        raise ConfigError(f"{opt}: the host name did not resolve within {resolve_timeout_s:g} s")
    if isinstance(found[0], Exception):
        e = found[0]
        raise ConfigError(f"{opt}: the host name does not resolve: {getattr(e, 'strerror', None) or e}")
    if group.process_id != 0:
        return
    family = socket.AF_INET6 if ":" in group.host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("::" if family == socket.AF_INET6 else "", group.port))
    except OSError as e:
        raise ConfigError(f"{opt}: process 0 runs the coordinator and cannot listen on port {group.port}: "
                          f"{e.strerror or e}") from None


def join(group: ProcessGroup | None, local_devices: int | None = None) -> None:
    """Join the run described by ``group`` (from :func:`process_group`).

    **Call before the first JAX computation.**  Selects the ``gloo`` CPU collectives,
    sets ``jax_num_cpu_devices`` when ``group.local_devices`` (or, for ``group=None``,
    ``local_devices``) is given, and calls :func:`jax.distributed.initialize`, which
    blocks until all ``num_processes`` processes have joined (up to
    ``group.timeout_s``).  ``group=None`` only applies ``local_devices``.
    """
    import jax

    ld = group.local_devices if group is not None else local_devices
    if ld is not None:
        jax.config.update("jax_num_cpu_devices", int(ld))
    if group is None:
        return
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=group.coordinator, num_processes=group.num_processes,
                               process_id=group.process_id, initialization_timeout=group.timeout_s)


#: Most differing keys that :func:`agree`'s message names.
AGREE_NAMES = 3
_FAILED = "\0failed"  # the record of a process that cannot run (not a dotted key)


def _flat(record: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in record.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


_MISSING = object()


def _canonical(value) -> str:
    return "\0missing" if value is _MISSING else json.dumps(value, sort_keys=True, default=str)


def _short(value) -> str:
    text = "not given" if value is _MISSING else _canonical(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _differences(records: list) -> str:
    """The keys (at most :data:`AGREE_NAMES`) whose values differ between the processes, with
    process 0's value and that of the first process that differs from it."""
    flats = [_flat(r) for r in records]
    parts = []
    for k in sorted(set().union(*flats)):
        values = [f.get(k, _MISSING) for f in flats]
        canon = [_canonical(v) for v in values]
        if len(set(canon)) > 1:
            i = next(i for i, c in enumerate(canon) if c != canon[0])
            parts.append(f"{k} is {_short(values[0])} on process 0 but {_short(values[i])} on process {i}")
    n = len(parts) - AGREE_NAMES
    more = f", and {n} more key{'s' if n > 1 else ''}" if n > 0 else ""
    return "; ".join(parts[:AGREE_NAMES]) + more


def _gather(what):
    import numpy as np
    from jax.experimental import multihost_utils

    try:
        return np.asarray(multihost_utils.process_allgather(what))
    except Exception as e:  # a process that ended before the comparison: Gloo times out
        raise ProcessLost("a process of this run ended before the processes compared their configurations "
                          f"(killed, or see its own error line): {type(e).__name__}: "
                          f"{' '.join(str(e).split())[:160]}") from None


def agree(record: dict, ignore=(), failed: str | None = None) -> None:
    """Check that every process of the run has the same ``record`` before it computes.

    ``record`` is a JSON-able dict (the command and its resolved configuration), to which
    the versions of jaxplat, jax and jaxlib are added (``versions.jax``, ...); its keys are
    flattened to dotted names, and those starting with a prefix in ``ignore`` are left out
    (settings that may differ between the processes).  Each process contributes the SHA-256
    of the canonical JSON (``process_allgather``), so every process reaches the same verdict;
    on a mismatch the records themselves are gathered so that the error can name what
    differs.  Also checks that every process has the same number of devices (the collectives
    need it).  Nothing in a one-process run.

    A process that cannot run (its configuration does not load) calls it with ``failed``,
    its one-line error, instead of a record: the others raise, naming that process and its
    error, and this call returns (the caller raises its own error).

    Raises:
        ConfigError: on every process but those that ``failed``: one line naming the first
            keys that differ (and their values on process 0 and on another process), the
            error of a process that failed.
        ProcessLost: a process ended before the comparison (Gloo gives up after 30 s).
    """
    import jax

    if jax.process_count() == 1:
        return
    import hashlib

    import numpy as np

    per_process = {}
    for d in jax.devices():
        per_process[d.process_index] = per_process.get(d.process_index, 0) + 1
    if len(set(per_process.values())) > 1:
        if failed is not None:
            return
        counts = ", ".join(f"process {i} has {n}" for i, n in sorted(per_process.items()))
        raise ConfigError(f"the processes of this run have different numbers of devices ({counts}; "
                          "--local-devices): every process needs the same number")
    from importlib import metadata

    versions = {}
    for name in ("jaxplat", "jax", "jaxlib"):
        try:
            versions[f"versions.{name}"] = metadata.version(name)
        except metadata.PackageNotFoundError:  # pragma: no cover - a source tree without install
            versions[f"versions.{name}"] = None
    flat = {k: v for k, v in {**_flat(record), **versions}.items() if not k.startswith(tuple(ignore))}
    if failed is not None:
        flat = {_FAILED: str(failed)}
    raw = json.dumps(flat, sort_keys=True, allow_nan=True, default=str).encode()
    digests = _gather(np.frombuffer(hashlib.sha256(raw).digest(), dtype=np.uint8))
    if (digests == digests[0]).all():
        return  # the same everywhere (if it is a failure, each process raises its own error)
    lengths = _gather(np.int32(len(raw))).reshape(-1)
    buf = np.zeros(int(lengths.max()), dtype=np.uint8)
    buf[:len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    texts = _gather(buf)
    if failed is not None:
        return
    records = [json.loads(bytes(texts[i, :int(n)]).decode()) for i, n in enumerate(lengths)]
    for i, r in enumerate(records):
        if _FAILED in r:
            raise ConfigError(f"process {i} of this run cannot run it: {r[_FAILED]}")
    what = _differences(records) or "their records differ"
    raise ConfigError(f"the processes of this run differ: {what}; every process needs the same command, "
                      "configuration and versions")


def same_on_every_process(tree):
    """``tree`` as process 0 has it, on every process (unchanged in a one-process run).

    Every leaf must have the same shape and dtype on every process.  Use it for values
    that each process computes for itself but that must be identical for the samples
    to form one study (e.g. a nominal controller from an optimisation whose round-off
    may differ between hosts).
    """
    import jax

    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.broadcast_one_to_all(tree)


def is_writer() -> bool:
    """True on the process that writes a run's results: process 0 (the only one, alone)."""
    import jax

    return jax.process_index() == 0
