"""In Chromium: a page of another origin cannot stop a run, read the feed or upload; a rebinding name is refused.

An "evil" page is served by a second small HTTP server on another port; it tries what the
view's security must stop (a ``no-cors`` Stop with a text/plain JSON body, a plain HTML
form posting to Stop, a ``no-cors`` upload of a real log, a WebSocket to ``/ws``), given the
session's id as if it knew it. The run is a test's feed (:class:`~tests.view.helpers.FakeRun`),
which keeps every datagram the view sends it.
"""

from __future__ import annotations

import http.server
import json
import threading

import pytest

from .helpers import (
    CHROMIUM_ARGS,
    FakeRun,
    chromium_or_skip,
    get_json,
    playwright_or_skip,
    session_of,
    start_view,
    wait_until,
)

WAIT_MS = 60_000  # a guard against a hang, never a timing check

EVIL_PAGE = """<!doctype html><html><body>
<iframe name="sink" id="sink"></iframe>
<form id="f" method="post" enctype="text/plain" target="sink">
  <input name='{"session": "SID", "x": "' value='"}'>
</form>
<script>
const VIEW = new URLSearchParams(location.search).get("view");
const SID = new URLSearchParams(location.search).get("sid");
window.report = {};
async function attack() {
  const r = window.report;
  try {
    await fetch(VIEW + "api/stop", {method: "POST", mode: "no-cors", headers: {"content-type": "text/plain"},
                                    body: JSON.stringify({session: SID})});
    r.stop = "sent";
  } catch (e) { r.stop = "error: " + e; }
  try {
    const log = await (await fetch("/log.parquet")).arrayBuffer();
    await fetch(VIEW + "api/upload?name=evil.parquet", {method: "POST", mode: "no-cors", body: log});
    r.upload = "sent";
  } catch (e) { r.upload = "error: " + e; }
  try {
    const got = await fetch(VIEW + "api/sessions");
    r.sessions = await got.text();
  } catch (e) { r.sessions = "error: " + e; }
  r.ws = await new Promise((resolve) => {
    const msgs = [];
    let ws;
    try { ws = new WebSocket(VIEW.replace("http", "ws") + "ws"); } catch (e) { resolve(["error: " + e]); return; }
    ws.onmessage = (e) => msgs.push(e.data);
    ws.onclose = () => resolve(msgs);
    setTimeout(() => resolve(msgs), 10000);
  });
  const f = document.getElementById("f");
  f.elements[0].name = f.elements[0].name.replace("SID", SID);
  f.action = VIEW + "api/stop";
  await new Promise((resolve) => { document.getElementById("sink").onload = resolve; f.submit();
                                   setTimeout(resolve, 10000); });
  r.form = "submitted";
  r.done = true;
}
attack();
</script></body></html>"""


def _evil_server(log_bytes: bytes):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            body, kind = (log_bytes, "application/octet-stream") if self.path.startswith("/log.parquet") else (
                EVIL_PAGE.encode(), "text/html")
            self.send_response(200)
            self.send_header("content-type", kind)
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.fixture(scope="module")
def browser():
    path = chromium_or_skip()
    sync_playwright = playwright_or_skip()
    with sync_playwright() as p:
        # rebind.attacker.example resolves to this machine, as a DNS-rebinding attacker's name would
        b = p.chromium.launch(executable_path=path,
                              args=[*CHROMIUM_ARGS, "--host-resolver-rules=MAP rebind.attacker.example 127.0.0.1"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def view(tmp_path_factory, logs):
    folder = tmp_path_factory.mktemp("view_evil")
    proc, url, feed_port = start_view(folder, logs=logs / "sim")
    yield proc, url, feed_port
    proc.stop()


def test_a_page_of_another_origin_cannot_stop_a_run_read_the_feed_or_upload(browser, view, logs):
    proc, url, feed_port = view
    run = FakeRun(feed_port, title="run under attack")
    evil = _evil_server((logs / "sim" / "position_short.parquet").read_bytes())
    page = browser.new_page()
    try:
        sid = wait_until(lambda: session_of(url, "run under attack"), 30, "the run is listed")["session"]
        held = get_json(url + "api/info")["open_logs"]["count"]
        page.goto(f"http://127.0.0.1:{evil.server_address[1]}/?view={url}&sid={sid}")
        page.wait_for_function("() => window.report.done === true", timeout=WAIT_MS)
        report = page.evaluate("() => window.report")
        assert report["stop"] == "sent" and report["upload"] == "sent" and report["form"] == "submitted"
        assert report["ws"] == []  # the WebSocket was refused: not one message
        assert report["sessions"].startswith("error")  # and a read of the API is blocked
        assert run.received == []  # the view sent the run nothing: no STOP
        assert get_json(url + "api/info")["open_logs"]["count"] == held  # nothing uploaded
        assert session_of(url, "run under attack")["state"] == "live"
        proc.wait_for("Origin 'http://127.0.0.1:", stream="stderr", timeout=30)
        # the view's own page, in the same browser, stops it
        mine = browser.new_page()
        mine.goto(url)
        mine.wait_for_function(f"() => pneuservoView.live.session === '{sid}'", timeout=WAIT_MS)
        mine.wait_for_selector("#stop:not([disabled])", timeout=WAIT_MS)
        mine.click("#stop")
        wait_until(lambda: run.stops, 30, "the page's Stop reaches the run")
        assert "HeadlessChrome" in run.stops[0]["by"] or "Chrome" in run.stops[0]["by"]
        mine.close()
    finally:
        page.close()
        evil.shutdown()
        run.close()


def test_a_rebinding_name_gets_nothing_from_the_view(browser, view):
    _, url, _ = view
    port = url.rsplit(":", 1)[1].strip("/")
    page = browser.new_page()
    try:
        response = page.goto(f"http://rebind.attacker.example:{port}/")
        assert response.status == 403 and "pneuservo-token" not in page.content()
        assert "refused" in json.loads(page.inner_text("body"))["error"]
        result = page.evaluate("""async () => { const r = await fetch('/api/sessions'); return [r.status, await r.text()]; }""")
        assert result[0] == 403
    finally:
        page.close()


def test_the_page_stays_on_its_run_and_its_lamp_says_run_gone_when_the_run_dies(browser, view):
    """A run watched live: a newer run is announced, not switched to; killed, the lamp says RUN GONE."""
    import subprocess
    import sys

    _, url, feed_port = view
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    watched = FakeRun(feed_port, title="watched run", pid=sleeper.pid, out="/data/rig/run1")
    page = browser.new_page()
    newer = None
    try:
        sid = wait_until(lambda: session_of(url, "watched run"), 30, "the run is listed")["session"]
        page.goto(url)
        page.wait_for_function(f"() => pneuservoView.live.session === '{sid}'", timeout=WAIT_MS)
        page.wait_for_selector("#lamp[data-lamp=running]", timeout=WAIT_MS)
        assert page.inner_text("#lamp") == "RUNNING"
        assert "/data/rig/run1" in page.inner_text("#lamp-run") and f"pid {sleeper.pid}" in page.inner_text("#lamp-run")
        assert "last data" in page.inner_text("#lamp-age")
        newer = FakeRun(feed_port, title="newer run")
        page.wait_for_selector("#notice-text:has-text('new run: newer run')", timeout=WAIT_MS)
        assert page.evaluate("() => pneuservoView.live.session") == sid  # still on the watched run
        watched.end()
        sleeper.kill()
        sleeper.wait()
        page.wait_for_selector("#lamp[data-lamp=gone]", timeout=WAIT_MS)
        assert page.inner_text("#lamp") == "RUN GONE — valve state unknown"
        assert f"process {sleeper.pid} is gone" in page.inner_text("#notice-text")
        assert page.evaluate("() => pneuservoView.live.session") == sid
    finally:
        page.close()
        watched.close()
        if newer is not None:
            newer.close()
        sleeper.kill()
