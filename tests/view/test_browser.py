"""The page in a real browser (Playwright driving Debian's Chromium) against runs in other processes.

One HIL run at real 1 kHz (the ``udp`` backend against ``hil serve --mode free``) is watched
live and stopped from the page, once for the module (:func:`stopped_run`); the tests then check
what the page showed, what the Stop did to the valves and the log, and that the replay of the
run's log shows the file's values. The safety rules of these runs tolerate this shared VM's
pauses (the tests are about the view; the timing figures are the benchmark's, never asserted)
and every wait has a generous limit that only guards against a hang.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sys
import urllib.request

import numpy as np
import pytest

from pneuservo.rt.safety import TripReason
from pneuservo.sim.logs import open_log, read_stream_table

from .helpers import (
    CHROMIUM_ARGS,
    Proc,
    chromium_or_skip,
    get_json,
    playwright_or_skip,
    start_hil_server,
    start_run,
    start_view,
    wait_until,
    write_io,
)

WAIT_MS = 60_000  # a guard against a hang (the first run of a fresh machine compiles kernels), never a timing check


@pytest.fixture(scope="module")
def browser():
    path = chromium_or_skip()
    sync_playwright = playwright_or_skip()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def root(tmp_path_factory, logs):
    """The view's logs folder: the simulated result of the session's fixture, and the runs of this module."""
    folder = tmp_path_factory.mktemp("view")
    shutil.copytree(logs / "sim", folder / "sim")
    return folder


@pytest.fixture(scope="module")
def view(root):
    proc, url, feed_port = start_view(root)
    yield proc, url, feed_port
    proc.stop()


def _console_errors(page) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    return errors


def _status(page, field: str) -> str:
    return page.inner_text(f'#status td[data-field="{field}"]')


def _last_t(page) -> float:
    return page.evaluate("() => { const t = pneuservoView.charts[0].u.data[0]; return t.length ? t[t.length - 1] : -1; }")


@pytest.fixture(scope="module")
def stopped_run(browser, view, root):
    """Watch a HIL run live, press Stop; returns what was seen."""
    proc, url, feed_port = view
    hil, hil_port = start_hil_server(root, feed_port, "--mode", "free", "--watchdog", "2000")
    io = write_io(root, "io_udp.toml", f'backend = "udp"\n[io.udp]\nport = {hil_port}\nmode = "free"\ntimeout = 5e-3',
                  feed_port)
    # tall enough for every chart: charts off screen are redrawn only when scrolled into view
    page = browser.new_page(viewport={"width": 1400, "height": 3000})
    errors = _console_errors(page)
    seen: dict = {"errors": errors, "page": page, "hil": hil}
    try:
        page.goto(url)
        run = start_run(root, io, root / "out", duration=60.0)
        seen["run"] = run
        page.wait_for_function("() => pneuservoView.charts.length > 0 && pneuservoView.charts[0].u.data[0].length > 20",
                               timeout=WAIT_MS)
        seen["first_t"] = _last_t(page)
        seen["first_points"] = page.evaluate("() => pneuservoView.charts.map(c => c.u.data[0].length)")
        seen["series_with_data"] = page.evaluate(
            "() => pneuservoView.charts.map(c => c.u.data.slice(1).every(s => s.some(v => v !== null)))")
        page.wait_for_function(f"() => {{ const t = pneuservoView.charts[0].u.data[0]; return t[t.length - 1] > "
                               f"{seen['first_t']} + 1.0; }}", timeout=WAIT_MS)
        seen["later_t"] = _last_t(page)
        seen["charts"] = page.evaluate("() => pneuservoView.charts.map(c => c.spec.id)")
        seen["state_while_running"] = _status(page, "feed")
        seen["session"] = page.evaluate("() => pneuservoView.live.session")
        page.click("#stop")
        page.wait_for_selector('#status td[data-field="outcome"]', timeout=WAIT_MS)
        seen["outcome"] = _status(page, "outcome")
        seen["safe"] = _status(page, "safe state")
        seen["valves"] = page.evaluate("""() => { const c = pneuservoView.charts.find(c => c.spec.id === 'valves');
            const d = c.u.data; return [d[1][d[1].length - 1], d[2][d[2].length - 1]]; }""")
        seen["exit_code"] = run.wait(WAIT_MS / 1000)
        seen["sessions"] = get_json(url + "api/sessions")
        yield seen
    finally:
        for p in ("run",):
            if p in seen:
                seen[p].stop()
        hil.stop()


def test_the_live_page_loads_without_console_errors_and_its_charts_follow_the_run(stopped_run):
    s = stopped_run
    assert s["errors"] == []
    assert {"position", "error", "pressure", "force", "valves", "deadband1", "deadband2", "theta_m", "theta_c",
            "theta_k", "theta_eta", "timing"} <= set(s["charts"])
    assert min(s["first_points"]) > 20 and all(s["series_with_data"])  # every chart, every line got data
    assert s["later_t"] > s["first_t"] + 1.0  # and kept receiving it while the run went on
    assert s["state_while_running"] == "running (live feed)"


def test_stop_puts_both_valves_at_5v_through_the_runtime_and_ends_the_run_with_a_complete_log(stopped_run, root):
    s = stopped_run
    assert "Stop pressed in pneuservo view" in s["outcome"] and "exit code 3" in s["outcome"]
    assert s["exit_code"] == 3  # the runtime's safe-state exit, not a crash
    assert s["safe"] == "SAFE STATE: both valves at 5 V"
    assert s["valves"] == [5.0, 5.0]  # the last rows the page drew
    result = open_log(root / "out" / "position_adaptive.parquet")
    names, _, _, table, complete = read_stream_table(root / "out" / "position_adaptive.arrows")
    assert complete and table.shape[0] == len(result.t)
    trip = result.metadata["rt"]["trip"]
    assert trip["reason"] == "operator_stop"
    after = np.round(result.t / 1e-3) >= trip["index"]
    assert after.any() and not after.all()  # rows after the trip show the valves at 5 V
    assert np.all(result["u1_cmd"][after] == 5.0) and np.all(result["u2_cmd"][after] == 5.0)
    assert np.all(result["trip"][after] == TripReason.OPERATOR_STOP)
    # the plant side: the run's 5 V reached the HIL server and was held there (its session summary)
    files = wait_until(lambda: list((root / "hil_sessions").glob("session-*.json")), 30, "the HIL session summary")
    summaries = [json.loads(p.read_text()) for p in files]
    assert summaries[-1]["valves_held_at_5V"]
    # the plant's 12-bit DAC outputs 5 V as the nearest of its 4096 levels over 0-10 V
    assert np.allclose(summaries[-1]["last_applied"], 5.0, rtol=0, atol=10.0 / 4095)
    # the page listed the plant server's own session beside the run's
    sources = {x["source"] for x in s["sessions"]["sessions"]}
    assert {"run", "hil serve"} <= sources


def test_the_download_link_gives_the_runs_log(stopped_run, view, root):
    _, url, _ = view
    with urllib.request.urlopen(f"{url}api/download/{stopped_run['session']}", timeout=30) as r:
        body = r.read()
    assert body == (root / "out" / "position_adaptive.parquet").read_bytes()


def _values_at(page) -> dict[str, tuple[str, ...]]:
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#values tbody tr')].map(
        tr => [tr.dataset.key, [...tr.querySelectorAll('td.num')].map(td => td.dataset.raw)]))""")


def test_a_replayed_log_and_an_overlay_show_the_values_of_their_files(stopped_run, browser, view, root):
    _, url, _ = view
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors = _console_errors(page)
    page.goto(url)
    page.click("#tab-replay")
    page.wait_for_selector('#log-a option[value="out/position_adaptive.parquet"]', state="attached", timeout=WAIT_MS)
    page.select_option("#log-a", "out/position_adaptive.parquet")
    page.select_option("#log-b", "sim/position_short.parquet")
    page.click("#open")
    page.wait_for_function("() => pneuservoView.replay.a && pneuservoView.replay.b && !document.getElementById('scrub').disabled",
                           timeout=WAIT_MS)
    a = open_log(root / "out" / "position_adaptive.parquet")
    b = open_log(root / "sim" / "position_short.parquet")
    # the whole series the charts were built from are the file's, bit for bit
    keys = ["t", "x", "x_d", "p1", "p2", "d_n1", "d_p2", "b0_1", "theta_m", "theta_eta"]
    got_a = page.evaluate("(keys) => keys.map(k => Array.from(pneuservoView.replay.a.cols[k]))", keys)
    for key, values in zip(keys, got_a):
        expected = a.t if key == "t" else a[key]
        assert np.array_equal(np.asarray(values, dtype=float), expected, equal_nan=True), key
    u1 = page.evaluate("() => Array.from(pneuservoView.replay.a.cols.u1)")
    assert np.array_equal(u1, a["u1_cmd"])
    # scrubbing: the values table shows, for both logs, the samples of their files at the cursor
    for i in (3, 250, len(b.t) - 1):
        t = float(b.t[i])
        page.eval_on_selector("#scrub", "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }", t)
        shown = _values_at(page)
        ta = float(shown["t"][0])
        ia = int(np.argmin(np.abs(a.t - ta)))
        ib = int(np.argmin(np.abs(b.t - float(shown["t"][1]))))
        assert abs(float(shown["t"][1]) - t) <= 1e-3  # the slider's step is the log's period
        for key in ("x", "x_d", "p1", "p2", "d_n1", "theta_k"):
            assert float(shown[key][0]) == pytest.approx(a[key][ia], abs=0, rel=0), (key, i)
            assert float(shown[key][1]) == pytest.approx(b[key][ib], abs=0, rel=0), (key, i)
    # the charts: A's trip marked where the file has it; swatches as drawn (B dashed, in its own colours); the
    # valves' 5 V line; the loop timing on a log axis; B shows no value past its end
    trip = page.evaluate("() => pneuservoView.eventSets[0].trip")
    first = int(np.flatnonzero(a["trip"] > 0)[0])
    assert trip["t"] == a.t[first] and trip["code"] == TripReason.OPERATOR_STOP
    swatches = page.evaluate("""() => [...document.querySelectorAll('[data-chart=position] .u-legend .u-series')]
        .slice(1).map(r => { const m = r.querySelector('.u-marker'); return [r.querySelector('.u-label').innerText.trim(),
        m.dataset.color, m.dataset.dash]; })""")
    looks = {label: (color, dash) for label, color, dash in swatches}
    assert looks["A: x"][1] == "" and looks["A: x_d (reference)"][1] == "6,4" and looks["B: x"][1] == "8,4"
    assert looks["A: x"][0] != looks["B: x"][0]
    assert [c["refs"] for c in page.evaluate("() => pneuservoView.layout") if c["id"] == "valves"] == [[[5.0, "5 V: valve centred (the safe state)"]]]
    assert page.evaluate("() => pneuservoView.charts.find(c => c.spec.id === 'timing').u.scales.y.distr") == 3
    end_b = float(b.t[-1]) + 0.05
    if end_b < float(a.t[-1]):
        page.eval_on_selector("#scrub", "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }", end_b)
        assert _values_at(page)["x"][1] == ""  # past B's end: no value of B
    assert errors == []
    page.close()


def test_a_file_that_is_not_a_pneuservo_log_gives_a_clear_message_on_the_page_and_in_the_terminal(browser, view, root,
                                                                                                  tmp_path):
    proc, url, _ = view
    bad = tmp_path / "notes.parquet"
    bad.write_bytes(b"these are my notes, not a log\n")
    page = browser.new_page()
    page.goto(url)
    page.click("#tab-replay")
    page.set_input_files("#upload-a", str(bad))
    page.click("#open")
    page.wait_for_selector("#notice:not([hidden])", timeout=WAIT_MS)
    text = page.inner_text("#notice-text")
    assert text.startswith("notes.parquet: not a pneuservo log")
    proc.wait_for("notes.parquet: not a pneuservo log", stream="stderr", timeout=30)
    page.close()


def test_a_feed_that_disappears_mid_run_is_reported_and_stop_still_reaches_the_run(browser, view, root):
    """The run's log writer is killed: the page and the terminal say the feed is lost; Stop falls back to SIGINT."""
    proc, url, feed_port = view
    io = write_io(root, "io_sim.toml", 'backend = "sim"\n[io.sim]\nrealtime = true', feed_port)
    page = browser.new_page()
    page.goto(url)
    run = start_run(root, io, root / "lost", duration=120.0, name="lost_run")
    try:
        def writer():
            for st in get_json(url + "api/sessions")["status"]:
                if st["state"] == "live" and st["source"] == "run" and st["stream"].startswith(str(root / "lost")):
                    return st
            return None

        st = wait_until(writer, 60, "the run appears in the view")
        page.wait_for_function(f"() => pneuservoView.live.session === '{st['session']}' && pneuservoView.charts.length",
                               timeout=WAIT_MS)
        assert st["writer_pid"] != st["pid"]
        os.kill(st["writer_pid"], signal.SIGKILL)
        page.wait_for_selector('#status td[data-field="feed"]:has-text("feed lost")', timeout=WAIT_MS)
        assert f"its log writer (process {st['writer_pid']}) is gone" in page.inner_text("#notice-text")
        proc.wait_for("feed lost: no data from", stream="stderr", timeout=30)
        assert page.is_enabled("#stop")
        page.click("#stop")
        page.wait_for_selector("#notice-text:has-text('SIGINT')", timeout=WAIT_MS)
        assert run.wait(WAIT_MS / 1000) == 130  # the runtime's SIGINT path: safe state, then exit
        result = open_log(root / "lost" / "position_adaptive.parquet")
        assert result.metadata["rt"]["trip"]["reason"] == "sigint"
        assert result["u1_cmd"][-1] == 5.0 and result["u2_cmd"][-1] == 5.0
    finally:
        run.stop()
        page.close()


def test_a_feed_port_in_use_and_a_remote_address_are_shown_on_the_page_and_in_the_terminal(browser, tmp_path):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    proc = Proc([sys.executable, "-m", "pneuservo", "view", "--port", "0", "--feed-port", str(port), "--bind", "0.0.0.0",
                 "--logs", str(tmp_path)], tmp_path, "view_taken")
    try:
        out = proc.wait_for("pneuservo view on ")
        http_port = int(out.split("pneuservo view on http://0.0.0.0:", 1)[1].split("/", 1)[0])
        err = proc.stderr
        assert f"UDP port {port} is in use" in err and "serving on 0.0.0.0, not only on this machine" in err
        page = browser.new_page()
        errors = _console_errors(page)
        page.goto(f"http://127.0.0.1:{http_port}/")
        page.wait_for_selector("#feed-error:not([hidden])", timeout=WAIT_MS)
        assert f"UDP port {port} is in use" in page.inner_text("#feed-error")
        assert "anyone who can reach it can watch the runs and press Stop" in page.inner_text("#warning")
        assert errors == []
        page.close()
    finally:
        proc.stop()
        taken.close()
