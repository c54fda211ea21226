"""The four studies give the numbers recorded for this CPU model (issue: one way down).

``tests/data/regression/<machine>/*.json`` are the ``summary.json`` files of the quick runs
of ``tests/regression_run.py`` (``QUICK``), one directory per CPU model
(``regression_run.machine()``).  History: they were first recorded with the code before the
restructuring (commit 0a24f0c), which the restructured tree reproduced (commit 423b584:
paper and rwa bit-identical, the Monte Carlo to 2.9e-13 relative, the optimiser to 1.8e-9);
intended numerical changes since (the O(n^3) doubling Lyapunov solver, the one-thread XLA
pool) were re-recorded (commit 4323930, on an "Intel(R) Xeon(R) Processor":
``intel-r-xeon-r-processor/``).  Issue 21 (the layered packages, one sampled-loop stack:
the paper's POF through ``pof_compensator`` -> ``sampling.fast_system`` ->
``loop.periodic_covariance`` instead of the lifted covariance) reproduced the AMD EPYC files
without re-recording, measured on this machine: ``rwa`` bit-identical (26790 numbers),
``mc`` to 2.1e-14 relative (69 of 99 numbers bit-identical), ``paper`` to 2.7e-12 (145 of
206; the worst is the time-simulation vs covariance check), ``optimize`` to 3.7e-10 (181 of
573; the worst is a full-order attenuation of the optimised design, after 240 optimiser
steps on the moved round-off).

Why per CPU model: on an AMD EPYC the code of the recording commit gives the numbers of
the current code there, and they differ from the Intel files by 3e-5 relative in the
paper POF attenuation, 4e-4 in the full-order spectral radius, up to 20 % in the
ill-conditioned spill-over-aware redesign and 6 % somewhere in the rwa study.  The same
machine reproduces itself bit for bit across processes and hash seeds (measured: paper
and rwa, two fresh processes each).  So each CPU model gets its own files, compared at
``rtol = 1e-9``, ``atol = 1e-9`` (the absolute floor only matters near zero; timings are
not compared); the study runs in a fresh process so that no earlier test's state can
enter.  A CPU model with no files skips with the command that records them.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from regression_run import DATA, QUICK, machine  # noqa: E402

SKIP = ("wall_time", "timing", "throughput", "seconds", "_s", "design_time", "compile")


def compare(a, b, path, out):
    if any(k in path.rsplit("/", 1)[-1] for k in SKIP) or "/timing" in path or "timings" in path:
        return
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert set(a) <= set(b), (path, set(a) - set(b))  # new entries may be added, none lost
        for k in a:
            compare(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            compare(x, y, f"{path}[{i}]", out)
    elif a is None:
        assert b is None, (path, a, b)  # an undefined value stays undefined
    elif isinstance(a, float) or isinstance(b, float):
        if not math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9):
            out.append((path, a, b))
    else:
        assert a == b, (path, a, b)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(QUICK))
def test_study_reproduces_the_numbers_recorded_for_this_cpu(name, tmp_path):
    ref_path = DATA / machine() / f"{name}.json"
    if not ref_path.exists():
        pytest.skip(f"no baseline for CPU {machine()!r}: record it with python tests/regression_run.py {name} --record "
                    "(with the code of a commit that reproduced the others)")
    r = subprocess.run([sys.executable, str(HERE / "regression_run.py"), name, str(tmp_path)], capture_output=True,
                       text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads((tmp_path / "summary.json").read_text())
    ref = json.loads(ref_path.read_text())
    bad = []
    compare(ref, got, name, bad)
    assert not bad, bad[:10]


def test_machine_names_a_directory():
    m = machine()
    assert m and "/" not in m and m == m.lower()
