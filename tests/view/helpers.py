"""Helpers of the view's tests: the view, a HIL server and runs in other processes; Chromium through Playwright."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

#: Debian's Chromium (``apt-get install -y chromium``); Playwright never downloads a browser of its own here
CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
#: safety rules that a pause of this shared VM does not trip: the tests are about the view, not the timing
TOLERANT_SAFETY = """[io.safety]
max_consecutive_misses = 1000000
max_miss_fraction = 1.0
link_fault_limit = 1000000
"""


def chromium_or_skip() -> str:
    """The Chromium executable, or skip the test saying how to get one."""
    for path in (os.environ.get("PNEUSERVO_CHROMIUM", ""), *CHROMIUM_CANDIDATES, shutil.which("chromium") or ""):
        if path and os.access(path, os.X_OK):
            return path
    pytest.skip("no Chromium found (apt-get install -y chromium, or PNEUSERVO_CHROMIUM=/path/to/chromium)")


def playwright_or_skip():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[test]')")
    return sync_playwright


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "400", "NO_COLOR": "1"}


class Proc:
    """A process of the test with its stdout/stderr in files; :meth:`stop` ends it (SIGTERM, then SIGKILL)."""

    def __init__(self, args: list[str], folder: Path, name: str, cwd: Path | None = None):
        self.out_path, self.err_path = folder / f"{name}.out", folder / f"{name}.err"
        self._out, self._err = open(self.out_path, "w"), open(self.err_path, "w")
        self.proc = subprocess.Popen(args, stdout=self._out, stderr=self._err, env=_env(), cwd=cwd)

    @property
    def stdout(self) -> str:
        return self.out_path.read_text()

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait_for(self, text: str, timeout: float = 60.0, stream: str = "stdout") -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            content = self.stdout if stream == "stdout" else self.stderr
            if text in content:
                return content
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not seen (exit {self.proc.poll()}); stdout: {self.stdout!r} stderr: {self.stderr!r}")

    def wait(self, timeout: float = 60.0) -> int:
        return self.proc.wait(timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        self._err.close()


def start_view(folder: Path, *args: str, logs: Path | None = None) -> tuple[Proc, str, int]:
    """``python -m pneuservo view --port 0 --feed-port 0``; returns it, the page's URL and the feed port."""
    view = Proc([sys.executable, "-m", "pneuservo", "view", "--port", "0", "--feed-port", "0",
                 "--logs", str(logs or folder), *args], folder, "view")
    line = view.wait_for("pneuservo view on ")
    url = line.split("pneuservo view on ", 1)[1].split()[0]
    feed = line.split("live feed: udp 127.0.0.1:", 1)[1].split(";")[0] if "live feed: udp" in line else "0"
    return view, url, int(feed)


def start_hil_server(folder: Path, feed_port: int, *args: str) -> tuple[Proc, int]:
    """``python -m pneuservo hil serve --port 0`` with its feed to ``feed_port``; returns it and its UDP port."""
    server = Proc([sys.executable, "-m", "pneuservo", "hil", "serve", "--port", "0", "--feed-port", str(feed_port),
                   "--log-dir", str(folder / "hil_sessions"), *args], folder, "hil")
    (folder / "hil_sessions").mkdir(exist_ok=True)
    line = server.wait_for("udp://")
    return server, int(line.split("udp://", 1)[1].split()[0].rsplit(":", 1)[1])


def write_io(folder: Path, name: str, body: str, feed_port: int) -> Path:
    path = folder / name
    path.write_text(f"[io]\n{body}\n[io.feed]\nport = {feed_port}\n{TOLERANT_SAFETY}")
    return path


def start_run(folder: Path, io: Path, out: Path, duration: float, name: str = "run", *extra: str) -> Proc:
    """``python -m pneuservo run position_adaptive`` (own deadband, as the HIL tests do), ``duration`` s."""
    return Proc([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io", str(io), "--out", str(out),
                 "--set", "calibration=none", "--set", f"duration={duration}", "--set",
                 f"metrics_start={duration / 2}", "--no-status", *extra], folder, name)


def view_token(url: str) -> str:
    """The token the view put in its page (what the page sends with Stop, open, upload and on its WebSocket)."""
    with urllib.request.urlopen(url, timeout=30) as r:
        html = r.read().decode()
    return html.split('name="pneuservo-token" content="', 1)[1].split('"', 1)[0]


def request(url: str, body: bytes | None = None, headers: dict[str, str] | None = None,
            method: str | None = None) -> tuple[int, bytes]:
    """``(status, body)`` of one HTTP request (an error status is returned, not raised)."""
    import urllib.error

    req = urllib.request.Request(url, data=body, method=method or ("POST" if body is not None else "GET"),
                                 headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def post_json(url: str, body, token: str) -> tuple[int, dict]:
    """A POST of the view's page: JSON body, JSON content type, the token."""
    code, raw = request(url, json.dumps(body).encode(), {"content-type": "application/json",
                                                         "x-pneuservo-token": token})
    return code, json.loads(raw)


def get_json(url: str, timeout: float = 10.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


def wait_until(predicate, timeout: float, what: str, interval: float = 0.05):
    """Poll ``predicate`` until it returns something true (returned), or fail saying ``what`` did not happen."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = predicate()
        if got:
            return got
        time.sleep(interval)
    raise AssertionError(f"within {timeout:g} s: {what}")


class FakeRun:
    """A run's feed as a test plays it: signed HELLO and ROWS to a view every ``interval`` s, from its own socket.

    Every datagram that comes back is kept raw (:attr:`received`, signed or not); a signed STOP
    quoting the run's nonce is answered with a signed STOP_ACK, as the log writer does.
    """

    def __init__(self, feed_port: int, title: str = "fake run", pid: int | None = None, interval: float = 0.2,
                 safe: float = 0.0, **hello):
        import socket
        import threading

        import numpy as np

        from pneuservo.rt import feed

        self.feed, self.np = feed, np
        self.nonce = feed.new_nonce()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.target = ("127.0.0.1", feed_port)
        self.columns = ["k", "ref", "x_meas", "u1_cmd", "u2_cmd", "safe", "trip"]
        self.hello_body = {"title": title, "source": "run", "mode": "position", "period": 1e-3, "pid": pid or os.getpid(),
                           "host": socket.gethostname(), "columns": self.columns, "decimation": 10,
                           "started": time.time(), **hello}
        self.safe = safe
        self.interval = interval
        self.received: list[bytes] = []
        self.stops: list[dict] = []
        self.k = 0
        self.seq = 0
        self._quiet = threading.Event()
        self._done = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _send(self, packet: bytes) -> None:
        self.sock.sendto(packet, self.target)

    def hello(self) -> None:
        self._send(self.feed.pack_json(self.feed.HELLO, self.nonce, self.hello_body))

    def _loop(self) -> None:
        next_hello = 0.0
        while not self._done.is_set():
            if not self._quiet.is_set():
                now = time.monotonic()
                if now >= next_hello:
                    self.hello()
                    next_hello = now + 0.5
                block = self.np.array([[self.k + 10 * j, 0.0, 0.0, 5.0, 5.0, self.safe, 0.0] for j in range(10)])
                self.k += 100
                self._send(self.feed.pack_rows(self.seq, block, self.nonce))
                self.seq += 1
            end = time.monotonic() + self.interval
            while time.monotonic() < end:
                try:
                    data, peer = self.sock.recvfrom(65536)
                except OSError:
                    continue
                self.received.append(data)
                try:
                    kind, nonce, body = self.feed.unpack(data)
                except ValueError:
                    continue
                if kind == self.feed.STOP and nonce == self.nonce:
                    self.stops.append(body)
                    self.sock.sendto(self.feed.pack_json(self.feed.STOP_ACK, self.nonce, {"ok": True}), peer)

    def silence(self) -> None:
        """Stop sending (as a run that was killed, or whose writer was)."""
        self._quiet.set()

    def end(self, outcome: dict | None = None) -> None:
        """Send END (and OUTCOME if given), then go quiet."""
        self._quiet.set()
        self._send(self.feed.pack_json(self.feed.END, self.nonce, {"rows": self.k, "lost": 0, "ending": "completed",
                                                                    "last": None}))
        if outcome is not None:
            self._send(self.feed.pack_json(self.feed.OUTCOME, self.nonce, outcome))

    def close(self) -> None:
        self._done.set()
        self.thread.join(5)
        self.sock.close()


def session_of(url: str, title: str) -> dict | None:
    """The view's status of the session titled ``title`` (None while it is not listed)."""
    for st in get_json(url + "api/sessions")["status"]:
        if st["title"] == title:
            return st
    return None
