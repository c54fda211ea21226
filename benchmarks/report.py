"""Markdown tables of a ``benchmarks/run.py --out FILE`` result (for docs/performance.md).

Usage::

    python benchmarks/report.py benchmarks/results/run_full.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def ms(s) -> str:
    if s is None:
        return "-"
    return f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.2f} s"


def timing_rows(title: str, timings: dict) -> list:
    out = [f"\n{title}\n", "| call | min | q1 | median | q3 | n |", "|---|---|---|---|---|---|"]
    for k, v in timings.items():
        out.append(f"| {k} | {ms(v['min'])} | {ms(v['q1'])} | {ms(v['median'])} | {ms(v['q3'])} | {v['n']} |")
    return out


def report(res: dict) -> str:
    m = res["machine"]
    lines = [f"machine: {m['cores']} cores, {m['cpu_model']}; started {res['started_utc']}, wall "
             f"{res['wall_time_s']:.0f} s; load average (1, 5, 15 min) {[round(x, 2) for x in res['load_average_start']]}"
             f" -> {[round(x, 2) for x in res['load_average_end']]}"]
    lines += ["", "| metric | value | target | |", "|---|---|---|---|"]
    from run import TARGETS

    for k, v in res["headline"].items():
        op, tv = TARGETS.get(k, ("", None))
        met = res["targets_met"].get(k)
        lines.append(f"| `{k}` | {'-' if v is None else f'{v:.4g}'} | {f'{op} {tv:g}' if tv is not None else '-'} | "
                     f"{'met' if met else 'missed' if met is not None else ''} |")
    for cfg, r in res["configs"].items():
        th = r.get("threads", {})
        lines.append(f"\n### {cfg}: OpenBLAS {th.get('openblas')}, {th.get('os_threads')} OS threads, "
                     f"load {[round(x, 2) for x in r.get('load_average_start', [])]} -> "
                     f"{[round(x, 2) for x in r.get('load_average_end', [])]}")
        for sec in ("forward", "fd", "dlyap", "optimize"):
            if sec in r:
                lines += timing_rows(f"{sec}:", r[sec]["timings"])
        if "stages" in r:
            for side in ("jaxplat", "scipy"):
                lines += timing_rows(f"stages, {side} ({r['stages']['dof']} DOF):", r["stages"][side])
        if "montecarlo" in r:
            lines += ["\nMonte Carlo (per sample):\n", "| strategy | jaxplat median (q1-q3) | SciPy median (q1-q3) | "
                      "speedup | compile | att. diff dB |", "|---|---|---|---|---|---|"]
            for k, v in r["montecarlo"].items():
                if "error" in v:
                    lines.append(f"| {k} | {v['error']} | | | | |")
                    continue
                a, b = v["per_sample_jaxplat"], v["per_sample_scipy"]
                lines.append(f"| {k} | {ms(a['median'])} ({ms(a['q1'])}-{ms(a['q3'])}) | {ms(b['median'])} "
                             f"({ms(b['q1'])}-{ms(b['q3'])}) | {v['speedup_vs_scipy']:.2f} | {v['compile_s']:.1f} s | "
                             f"{v['attenuation_max_abs_diff_db']:.1e} |")
        if "compile" in r:
            lines += ["\ngradient compile:\n", "| n_sub | DOF | trace+lower | XLA compile | total | StableHLO lines | "
                      "gradient (median) |", "|---|---|---|---|---|---|---|"]
            for row in r["compile"]:
                lines.append(f"| {row['n_sub']} | {row['dof']} | {row['trace_lower_s']:.1f} s | "
                             f"{row['xla_compile_s']:.1f} s | {row['grad_compile_s']:.1f} s | {row['stablehlo_lines']} | "
                             f"{ms(row['gradient']['median'])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    print(report(json.loads(Path(sys.argv[1]).read_text())))
