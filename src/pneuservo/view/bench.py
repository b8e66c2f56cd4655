"""The view's benchmark figure: the loop's lateness with a browser watching the live feed, and without.

:func:`bench_view` runs the paper's 1 Hz position scenario on the ``sim`` backend paced at
1 kHz (``sleep_spin``, no real-time settings: the configuration a browser on the same
machine disturbs most), each run as ``pneuservo run`` in its own process with its feed going
to a ``pneuservo view`` in another. Runs alternate between no page open ("without") and a
headless Chromium page showing the run's live charts ("with"), in pairs whose order
alternates, so that a change of this shared machine's load falls on both. Each figure is a
dict with the fields of :class:`pneuservo.bench.report.Measurement`; the full run repeats it with the loop's real-time
settings (SCHED_FIFO, mlockall, frozen GC: ``_rt`` figures). The details hold every
run's lateness percentiles, missed periods, the load average before and after each run and
the machine. They are figures, never test assertions.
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

from .server import PAGE_INTERVAL

__all__ = ["bench_view", "TARGETS", "CHROMIUM_ARGS"]

#: issue 14: the loop's lateness with a browser attached within 10 % of without (ratio of the p99s)
TARGETS = {"view_lateness_p99_ratio": (1.10, "-", "<="), "view_lateness_p99_ratio_rt": (1.10, "-", "<=")}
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
    target = TARGETS.get(name)
    return {"name": name, "value": float(value), "unit": unit, "description": description,
            "target": None if target is None else target[0], "direction": "" if target is None else target[2],
            "details": details}


def _start_view(folder: Path):
    """``python -m pneuservo.view --port 0 --feed-port 0`` in another process; returns it, its URL and feed port."""
    log = open(folder / "view.out", "w")
    proc = subprocess.Popen([sys.executable, "-m", "pneuservo.view", "--port", "0", "--feed-port", "0", "--logs",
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


def _run(folder: Path, io: Path, duration: float, label: str) -> dict[str, Any]:
    """One ``pneuservo run`` in its own process; its timing summary and the load around it."""
    out = folder / label
    load_before = list(os.getloadavg())
    subprocess.run([sys.executable, "-m", "pneuservo.rt", "run", "position_adaptive", "--io", str(io), "--out",
                    str(out), "--set", "calibration=none", "--set", f"duration={duration}", "--set",
                    f"metrics_start={duration / 2}", "--no-status"], capture_output=True, timeout=duration * 10 + 120)
    summary = json.loads((out / "position_adaptive_summary.json").read_text())
    t = summary["timing"]
    return {"label": label, "lateness_us": t["lateness_us"], "misses_per_10k": t["misses_per_10k"],
            "periods": t["periods"], "load_before": load_before, "load_after": list(os.getloadavg()),
            "message": summary["message"]}


def bench_view(quick: bool = False, progress: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """The figures (see the module docstring); ``quick``: one pair of 2 s runs, else three pairs of 10 s runs."""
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
    folder = Path(tempfile.mkdtemp(prefix="pneuservo-bench-view-"))
    configs = (("", False),) if quick else (("", False), ("_rt", True))
    runs: dict[str, list[dict[str, Any]]] = {suffix: [] for suffix, _ in configs}
    view = log = None
    version = "?"
    try:
        view, log, url, feed_port = _start_view(folder)
        for suffix, realtime in configs:
            io = folder / f"io{suffix}.toml"
            io.write_text(_IO.format(port=feed_port, realtime=str(realtime).lower()))
        _run(folder, folder / "io.toml", 0.5, "warm_up")  # kernels loaded, files cached before the first measured run
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            version = browser.version
            try:
                for suffix, _ in configs:
                    for pair in range(pairs):
                        order = ("without", "with") if pair % 2 == 0 else ("with", "without")
                        for kind in order:
                            say(f"view: lateness {kind} a browser{' (real-time settings)' if suffix else ''} "
                                f"({pair + 1}/{pairs})")
                            runs[suffix].append({"kind": kind, **_measure(browser, url, folder, folder / f"io{suffix}.toml",
                                                                         duration, f"{kind}{suffix}_{pair}", kind)})
            finally:
                browser.close()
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
    for suffix, realtime in configs:
        out.extend(_figures(runs[suffix], suffix, realtime, duration, pairs, version, machine))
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
             machine: dict[str, Any]) -> list[dict[str, Any]]:
    def med(kind: str, q: str) -> float:
        return statistics.median(r["lateness_us"][q] for r in runs if r["kind"] == kind)

    def misses(kind: str) -> float:
        return statistics.median(r["misses_per_10k"] for r in runs if r["kind"] == kind)

    setting = "with the real-time settings" if realtime else "no real-time settings"
    details = {"runs": runs, "pairs": pairs, "duration_s": duration, "browser": f"Chromium {version} (headless)",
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


if __name__ == "__main__":  # pragma: no cover - `python -m pneuservo.view.bench [--quick]`
    quick = "--quick" in sys.argv
    figures = bench_view(quick, progress=lambda name: print(f"... {name}", file=sys.stderr, flush=True))
    for f in figures:
        print(f"{f['name']:32s} {f['value']:12.4g} {f['unit']:4s} {f['description']}")
    print(json.dumps(figures, indent=1, default=float))
