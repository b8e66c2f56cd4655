"""The view's benchmark figure: the loop's lateness with a browser watching the live feed, and without (``pneuservo
bench --only view``; a full ``pneuservo bench`` runs it too).

:func:`bench_view` runs the paper's 1 Hz position scenario on the ``sim`` backend paced at
1 kHz (``sleep_spin``, no real-time settings: the configuration a browser on the same
machine disturbs most), each run as ``pneuservo run`` in its own process with its feed going
to a ``pneuservo view`` in another. Runs alternate between no page open ("without") and a
headless Chromium page showing the run's live charts ("with"), in pairs whose order
alternates, so that a change of this shared machine's load falls on both. Each figure is a
dict with the fields of :class:`pneuservo.bench.report.Measurement`; the full run repeats it with the loop's real-time
settings (SCHED_FIFO, mlockall, frozen GC: ``_rt`` figures), and with them and the
recommended placement (``_rt_pinned``, docs/view.md): the loop pinned to one CPU
(``[io.timing] cpu``, the last CPU by default), the view moving itself off it on its own
(:mod:`pneuservo.view.cpus`, learnt from the run's feed) and the browser started off it
(``sched_setaffinity`` around its launch, as ``taskset -c 0 chromium`` would). The details hold every
run's lateness percentiles, missed periods, the load average before and after each run, the
hypervisor's steal time during it and the machine. They are figures, never test assertions.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from ..view.server import PAGE_INTERVAL
from .report import target_of

__all__ = ["bench_view", "CONFIGS", "CHROMIUM_ARGS"]

#: the configurations measured: figure suffix, the loop's real-time settings, the loop pinned to a CPU (the
#: recommended one, docs/view.md: ``[io.timing] cpu``, the view off it on its own, the browser started off it)
CONFIGS = (("", False, False), ("_rt", True, False), ("_rt_pinned", True, True))
#: Debian's Chromium, headless, never reaching the network
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
_IO = """[io]
backend = "sim"
[io.sim]
realtime = true
[io.timing]
strategy = "sleep_spin"
realtime = {realtime}
cpu = {cpu}
[io.feed]
port = {port}
[io.safety]
max_consecutive_misses = 1000000
max_miss_fraction = 1.0
"""


def _chromium() -> str | None:
    for path in (os.environ.get("PNEUSERVO_CHROMIUM", ""), "/usr/bin/chromium", "/usr/bin/chromium-browser",
                 shutil.which("chromium") or ""):
        if path and os.access(path, os.X_OK):
            return path
    return None


def _machine() -> dict[str, Any]:
    cpu = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cpus": os.cpu_count(), "kernel": platform.release(), "python": platform.python_version()}


def _figure(name: str, value: float, unit: str, description: str, details: dict[str, Any]) -> dict[str, Any]:
    target = target_of(name)
    return {"name": name, "value": float(value), "unit": unit, "description": description,
            "target": None if target is None else target[0], "direction": "" if target is None else target[2],
            "details": details}


def _start_view(folder: Path):
    """``pneuservo view --port 0 --feed-port 0`` in another process; returns it, its URL and feed port."""
    log = open(folder / "view.out", "w")
    proc = subprocess.Popen([sys.executable, "-m", "pneuservo", "view", "--port", "0", "--feed-port", "0", "--logs",
                             str(folder)], stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "400"})
    end = time.monotonic() + 60
    while time.monotonic() < end:
        text = (folder / "view.out").read_text()
        if "pneuservo view on " in text:
            url = text.split("pneuservo view on ", 1)[1].split()[0]
            feed = int(text.split("live feed: udp 127.0.0.1:", 1)[1].split(";")[0])
            return proc, log, url, feed
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    log.close()
    raise RuntimeError(f"the view did not start: {(folder / 'view.out').read_text()}")


def _steal_s() -> float:
    """CPU time the hypervisor gave to others while this VM wanted it (``steal`` of ``/proc/stat``, all CPUs), s."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = fh.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def _run(folder: Path, io: Path, duration: float, label: str) -> dict[str, Any]:
    """One ``pneuservo run`` in its own process; its timing summary, the load and the steal time around it."""
    out = folder / label
    load_before = list(os.getloadavg())
    steal = _steal_s()
    subprocess.run([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io", str(io), "--out",
                    str(out), "--set", "calibration=none", "--set", f"duration={duration}", "--set",
                    f"metrics_start={duration / 2}", "--no-status"], capture_output=True, timeout=duration * 10 + 120)
    summary = json.loads((out / "position_adaptive_summary.json").read_text())
    t = summary["timing"]
    return {"label": label, "lateness_us": t["lateness_us"], "misses_per_10k": t["misses_per_10k"],
            "periods": t["periods"], "load_before": load_before, "load_after": list(os.getloadavg()),
            "steal_s": _steal_s() - steal,
            "message": summary["message"]}


def _cpus_of(pid: int) -> str:
    """``Cpus_allowed_list`` of process ``pid`` (the details say where the view and the browser ran)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            return next((line.split(":", 1)[1].strip() for line in fh if line.startswith("Cpus_allowed_list")), "?")
    except OSError:
        return "?"


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (the browser's processes under Playwright's driver)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/task/{p}/children", encoding="ascii") as fh:
                kids = [int(x) for x in fh.read().split()]
        except OSError:
            kids = []
        out.extend(kids)
        todo.extend(kids)
    return out


def bench_view(quick: bool = False, progress: Callable[[str], Any] | None = None, only: tuple[str, ...] = (),
               loop_cpu: int | None = None) -> list[dict[str, Any]]:
    """The figures (see the module docstring); ``quick``: one pair of 2 s runs, else three pairs of 10 s runs.

    ``only``: the suffixes of :data:`CONFIGS` to measure (default: ``""`` when quick, all otherwise);
    ``loop_cpu``: the CPU the pinned configuration's loop runs on (default: the last one).
    """
    say = progress or (lambda name: None)
    machine = _machine()
    duration, pairs = (2.0, 1) if quick else (10.0, 3)
    chromium = _chromium()
    description = ("loop lateness p99 with a browser page showing the live feed / without (sim backend paced at "
                   "1 kHz, sleep_spin, no real-time settings)")
    if chromium is None:
        return [_figure("view_lateness_p99_ratio", math.nan, "-", description,
                        {"skipped": "no Chromium (apt-get install -y chromium)", "machine": machine})]
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return [_figure("view_lateness_p99_ratio", math.nan, "-", description,
                        {"skipped": "the playwright package is not installed", "machine": machine})]
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1] if loop_cpu is None else int(loop_cpu)
    wanted = only or (("",) if quick else tuple(c[0] for c in CONFIGS))
    configs = [c for c in CONFIGS if c[0] in wanted and (not c[2] or len(allowed) > 1)]
    folder = Path(tempfile.mkdtemp(prefix="pneuservo-bench-view-"))
    runs: dict[str, list[dict[str, Any]]] = {suffix: [] for suffix, _, _ in configs}
    where: dict[str, dict[str, Any]] = {}
    view = log = None
    version = "?"
    try:
        view, log, url, feed_port = _start_view(folder)
        for suffix, realtime, pinned in configs:
            io = folder / f"io{suffix}.toml"
            io.write_text(_IO.format(port=feed_port, realtime=str(realtime).lower(), cpu=cpu if pinned else -1))
        _run(folder, folder / f"io{configs[0][0]}.toml", 0.5, "warm_up")  # kernels loaded, files cached before the first measured run
        # the unpinned configurations first: the view moves off a pinned loop's CPU (view/cpus.py) and stays there
        for suffix, _, pinned in configs:
            io = folder / f"io{suffix}.toml"
            if pinned:  # the view learns the loop's CPU from the run's feed (its second HELLO, 1 s in)
                _run(folder, io, 1.5, f"warm_up{suffix}")
            off = [c for c in allowed if c != cpu] if pinned else allowed
            os.sched_setaffinity(0, off)  # Playwright's driver, and the browser it starts, inherit it
            try:
                pw = sync_playwright().start()
                browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            finally:
                os.sched_setaffinity(0, allowed)
            version = browser.version
            try:
                kids = _children(os.getpid())
                where[suffix] = {"loop_cpu": cpu if pinned else None, "view_cpus": _cpus_of(view.pid),
                                 "browser_cpus": sorted({_cpus_of(k) for k in kids if k != view.pid})}
                for pair in range(pairs):
                    order = ("without", "with") if pair % 2 == 0 else ("with", "without")
                    for kind in order:
                        say(f"view: lateness {kind} a browser{' (real-time settings)' if suffix else ''}"
                            f"{f' (loop on CPU {cpu})' if pinned else ''} ({pair + 1}/{pairs})")
                        runs[suffix].append({"kind": kind, **_measure(browser, url, folder, io, duration,
                                                                     f"{kind}{suffix}_{pair}", kind)})
            finally:
                browser.close()
                pw.stop()
    finally:
        if view is not None:
            view.terminate()
            try:
                view.wait(10)
            except subprocess.TimeoutExpired:
                view.kill()
                view.wait()
        if log is not None:
            log.close()
        shutil.rmtree(folder, ignore_errors=True)
    out: list[dict[str, Any]] = []
    for suffix, realtime, pinned in configs:
        out.extend(_figures(runs[suffix], suffix, realtime, duration, pairs, version, machine, where.get(suffix, {}),
                            cpu if pinned else None))
    return out


def _measure(browser, url: str, folder: Path, io: Path, duration: float, label: str, kind: str) -> dict[str, Any]:
    """One run, with a page open on the view (``kind == "with"``) or none."""
    page = None
    if kind == "with":
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        for attempt in range(2):  # a page that did not connect (a busy machine) is loaded once more
            page.goto(url)
            try:
                page.wait_for_function("() => window.pneuservoView && pneuservoView.ws && "
                                       "pneuservoView.ws.readyState === 1", timeout=30_000)
                break
            except Exception:
                if attempt:
                    raise
    r = _run(folder, io, duration, label)
    if page is not None:  # how much the page drew: the figure is about a page that really followed the run
        r["points_drawn"] = page.evaluate("() => pneuservoView.charts.length ? pneuservoView.charts[0].u.data[0].length : 0")
        page.close()
    return r


def _figures(runs: list[dict[str, Any]], suffix: str, realtime: bool, duration: float, pairs: int, version: str,
             machine: dict[str, Any], where: dict[str, Any], cpu: int | None) -> list[dict[str, Any]]:
    def med(kind: str, q: str) -> float:
        return statistics.median(r["lateness_us"][q] for r in runs if r["kind"] == kind)

    def misses(kind: str) -> float:
        return statistics.median(r["misses_per_10k"] for r in runs if r["kind"] == kind)

    setting = "with the real-time settings" if realtime else "no real-time settings"
    if cpu is not None:
        setting += f", the loop pinned to CPU {cpu}, the view and the browser off it"
    details = {"runs": runs, "cpus": where, "pairs": pairs, "duration_s": duration, "browser": f"Chromium {version} (headless)",
               "feed_rate_hz": 100.0, "page_interval_s": PAGE_INTERVAL, "realtime_settings": realtime, "machine": machine,
               "without": {q: med("without", q) for q in ("p50", "p99", "p99.9", "max")},
               "with": {q: med("with", q) for q in ("p50", "p99", "p99.9", "max")},
               "misses_per_10k": {"without": misses("without"), "with": misses("with")}}
    p99_without, p99_with = med("without", "p99"), med("with", "p99")
    return [
        _figure(f"view_lateness_p99_ratio{suffix}", p99_with / p99_without if p99_without > 0 else math.nan, "-",
                f"loop lateness p99 with a browser page showing the live feed / without (sim backend paced at 1 kHz, "
                f"sleep_spin, {setting}; median of {pairs} alternating pairs)", details),
        _figure(f"view_lateness_p99_without{suffix}", p99_without, "µs",
                f"loop lateness p99 without a browser ({setting}, median of runs)", {"machine": machine}),
        _figure(f"view_lateness_p99_with{suffix}", p99_with, "µs",
                f"loop lateness p99 with a browser showing the live feed ({setting}, median of runs)", {"machine": machine}),
        _figure(f"view_misses_per_10k_ratio{suffix}", (misses("with") + 1.0) / (misses("without") + 1.0), "-",
                f"missed periods per 10,000 with a browser / without ({setting}; +1 each: no division by zero)",
                {"machine": machine}),
    ]
