"""The C reference simulations, timed in the same run as pneuservo, and the ratios to them.

``reference_c/`` holds two C programs that simulate a comparable pneumatic servo closed loop
(10 states: rod, two chambers, two 2nd-order spools, two sensor filters; RK4 at 10 kHz,
PD control at 1 kHz, ISO 6358 flow, deadband, leakage, end stops) — not pneuservo's
model, but a yardstick of what compiled code does with a model of this size on this
machine (``reference_c/README.md``). Because the machine is shared and its speed moves
between minutes, pneuservo's figures are reported as ratios to these, measured in the
same run:

* ``c_single_rtf``: ``sim.c`` (``gcc -O2``), one 10 s run, real-time factor (median of 21);
* ``c_simd_2_threads``: ``sim_simd.c`` (``gcc -O3 -march=native -ffast-math -fopenmp``),
  1000 seeded parameter sets × 10 s on 2 threads, simulated s per wall s (median of 3).

Without a C compiler (or OpenMP) the references are skipped with a note.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path

from .report import Measurement, measurement

__all__ = ["bench_c_references", "ratio_measurements", "build_references"]

#: (name in the report, pneuservo figure, C figure, what is compared)
RATIOS = (
    ("ratio_closed_loop_kernel_to_c_single", "closed_loop_rtf_kernel", "c_single_rtf",
     "pneuservo's compiled closed loop / the C single run (real-time factors)"),
    ("ratio_run_scenario_to_c_single", "closed_loop_rtf_run_scenario", "c_single_rtf",
     "whole pneuservo.run(plan) / the C single run (real-time factors)"),
    ("ratio_batch_2_cores_to_c_simd", "batch_2_cores", "c_simd_2_threads",
     "pneuservo.run(plans) on 2 workers / the C SIMD batch on 2 threads (sim s per wall s)"),
)


def _source(name: str) -> Path:
    return Path(str(resources.files("pneuservo.bench") / "reference_c" / name))


def build_references(folder: Path) -> tuple[dict[str, Path], list[str]]:
    """Compile the C references into ``folder``; returns the binaries built and notes on what was not."""
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return {}, ["no C compiler (gcc/cc) found: the C references are skipped"]
    built: dict[str, Path] = {}
    notes: list[str] = []
    jobs = {
        "single": [cc, "-O2", "-o", str(folder / "sim_O2"), str(_source("sim.c")), "-lm"],
        "simd": [cc, "-O3", "-march=native", "-mprefer-vector-width=512", "-ffast-math", "-fopenmp", "-o",
                 str(folder / "sim_simd"), str(_source("sim_simd.c")), "-lm"],
    }
    for name, cmd in jobs.items():
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode == 0:
            built[name] = Path(cmd[cmd.index("-o") + 1])
        else:
            notes.append(f"the C reference {name!r} did not build ({proc.stderr.strip()[:200]}): skipped")
    return built, notes


def _params_file(folder: Path, n: int) -> Path:
    """The 1000 seeded parameter sets of ``reference_params.batch_params``, as the binary the SIMD program reads."""
    sys.path.insert(0, str(_source("reference_params.py").parent))
    try:
        import reference_params  # the project's shared reference constants, unchanged
    finally:
        sys.path.pop(0)
    path = folder / f"params_batch_{n}.bin"
    reference_params.batch_params(n).tofile(path)
    return path


def _run(cmd: list[str], threads: int | None = None) -> dict:
    env = dict(os.environ)
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd[0]} failed: {proc.stderr[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


class CReferences:
    """The built C references of one benchmark run (a temporary folder; :meth:`close` removes it)."""

    def __init__(self) -> None:
        self.folder = Path(tempfile.mkdtemp(prefix="pneuservo-c-reference-"))
        self.binaries, self.notes = build_references(self.folder)

    def single(self, tend: float = 10.0, reps: int = 21) -> Measurement | None:
        """``c_single_rtf``: real-time factor of one C run (median of ``reps``)."""
        if "single" not in self.binaries:
            return None
        out = _run([str(self.binaries["single"]), "single", str(reps), str(tend)])
        return measurement("c_single_rtf", out["rtf"], "× real time",
                           f"C reference sim.c (gcc -O2), one {tend:g} s run, median of {reps}",
                           ns_per_step=out["ns_per_step"])

    def simd(self, n: int = 1000, tend: float = 10.0, reps: int = 3, threads: int = 2) -> Measurement | None:
        """``c_simd_2_threads``: simulated s per wall s of the C SIMD batch on ``threads`` threads."""
        if "simd" not in self.binaries:
            return None
        params = _params_file(self.folder, n)
        out = _run([str(self.binaries["simd"]), str(params), str(n), str(tend), str(reps)], threads=threads)
        return measurement(f"c_simd_{threads}_threads", out["sim_s_per_wall_s"], "sim s / wall s",
                           f"C reference sim_simd.c (-O3 -march=native -ffast-math, OpenMP), {n} × {tend:g} s on "
                           f"{out['threads']} threads, median of {reps}", ns_per_step_per_sim=out["ns_per_step_per_sim"])

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def bench_c_references(quick: bool = False) -> tuple[list[Measurement], list[str]]:
    """Both C references (small sizes with ``quick``); returns the figures and notes on what was skipped."""
    refs = CReferences()
    try:
        out = [m for m in (refs.single(3.0 if quick else 10.0, 3 if quick else 21),
                           refs.simd(64 if quick else 1000, 3.0 if quick else 10.0, 1 if quick else 3)) if m]
        return out, refs.notes
    finally:
        refs.close()


def ratio_measurements(measured: list[Measurement]) -> list[Measurement]:
    """The ratios of :data:`RATIOS` for the figures present in ``measured`` (same run)."""
    by_name = {m.name: m for m in measured}
    out = []
    for name, ours, theirs, what in RATIOS:
        if ours in by_name and theirs in by_name and by_name[theirs].value > 0:
            out.append(measurement(name, by_name[ours].value / by_name[theirs].value, "×", what,
                                   pneuservo=by_name[ours].value, c_reference=by_name[theirs].value))
    return out
