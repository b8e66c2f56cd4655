"""Who may use a view: the Host, Origin and token checks, the feed's signatures, the limits on what a page sends.

Raw HTTP requests, WebSockets and datagrams against one view in another process (the
browser's own behaviour is in test_security_browser.py).
"""

from __future__ import annotations

import asyncio
import http.client
import io
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from pneuservo.rt import feed

from .helpers import FakeRun, get_json, post_json, request, session_of, start_view, view_token, wait_until

MAX_LOG_MB = 16


@pytest.fixture(scope="module")
def root(tmp_path_factory, logs):
    folder = tmp_path_factory.mktemp("secure_view")
    shutil.copytree(logs / "sim", folder / "sim")
    return folder


@pytest.fixture(scope="module")
def view(root, tmp_path_factory):
    proc, url, feed_port = start_view(tmp_path_factory.mktemp("secure_view_out"), "--max-log-mb", str(MAX_LOG_MB),
                                      "--max-held-mb", str(4 * MAX_LOG_MB), logs=root)
    port = int(url.rsplit(":", 1)[1].strip("/"))
    yield proc, url, feed_port, port
    proc.stop()


def raw(port: int, method: str, path: str, headers: dict[str, str], body: bytes | None = None) -> tuple[int, bytes]:
    """One request with exactly these headers (``Host`` as given: a rebinding page's request)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        for k, v in headers.items():
            conn.putheader(k, v)
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


ROUTES = ["/", "/api/info", "/api/sessions", "/api/logs", "/static/app.js", "/api/data/x", "/api/file/x",
          "/api/download/x"]


def test_a_rebinding_host_a_foreign_origin_and_a_cross_site_request_are_refused_on_every_route(view):
    proc, url, _, port = view
    good = f"127.0.0.1:{port}"
    for path in ROUTES:
        assert raw(port, "GET", path, {})[0] == 400  # no Host at all: HTTP/1.1 itself refuses it
        for headers in ({"Host": f"rebind.attacker.example:{port}"}, {"Host": "127.0.0.1"},
                        {"Host": good, "Origin": "http://evil.example:8000"},
                        {"Host": good, "Origin": f"http://localhost:{port + 1}"},
                        {"Host": good, "Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "cors"}):
            code, body = raw(port, "GET", path, headers)
            assert code == 403 and json.loads(body)["error"].startswith("refused"), (path, headers)
    for path in ("/api/stop", "/api/open", "/api/upload"):
        code, _ = raw(port, "POST", path, {"Host": f"rebind.attacker.example:{port}", "Content-Type": "application/json",
                                           "X-Pneuservo-Token": view_token(url)}, b"{}")
        assert code == 403, path
    # the view's own names are answered
    for host in (good, f"localhost:{port}", f"[::1]:{port}"):
        assert raw(port, "GET", "/api/info", {"Host": host, "Origin": f"http://{host}"})[0] == 200, host
    # a link from another site to the page itself opens it (a navigation: the token stays in the page)
    assert raw(port, "GET", "/", {"Host": good, "Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "navigate"})[0] == 200
    proc.wait_for("is not this view's", stream="stderr", timeout=30)


def _ws_refused(url: str, token: str | None, **kwargs) -> bool:
    import websockets

    async def attempt():
        target = url.replace("http", "ws") + "ws" + (f"?token={token}" if token is not None else "")
        try:
            async with websockets.connect(target, open_timeout=30, **kwargs) as ws:
                await asyncio.wait_for(ws.recv(), 30)
        except websockets.InvalidStatus as exc:
            return exc.response.status_code == 403
        return False

    return asyncio.run(attempt())


def test_the_websocket_needs_this_views_host_origin_and_token(view):
    _, url, _, port = view
    token = view_token(url)
    assert _ws_refused(url, None)
    assert _ws_refused(url, "guessed")
    assert _ws_refused(url, token, origin="http://evil.example:8000")
    assert _ws_refused(url.replace("127.0.0.1", "rebind.attacker.example"), token, host="127.0.0.1", port=port)
    assert not _ws_refused(url, token, origin=f"http://127.0.0.1:{port}")


@pytest.mark.parametrize("path, good_body", [("api/stop", b'{"session": "0123"}'),
                                             ("api/open", b'{"path": "sim/position_short.parquet"}'),
                                             ("api/upload?name=x.parquet", b"PAR1 not a log")])
def test_state_changing_routes_need_the_pages_token_and_their_content_type(view, path, good_body):
    _, url, _, _ = view
    token = view_token(url)
    kind = "application/octet-stream" if "upload" in path else "application/json"
    for headers, expected in (({"content-type": "text/plain"}, 403),  # a <form enctype=text/plain>, a no-cors fetch
                              ({"content-type": kind}, 403),
                              ({"content-type": kind, "x-pneuservo-token": "guessed"}, 403),
                              ({"content-type": "text/plain", "x-pneuservo-token": token}, 415),
                              ({"content-type": "application/x-www-form-urlencoded", "x-pneuservo-token": token}, 415)):
        code, body = request(url + path, good_body, headers)
        assert code == expected and json.loads(body)["error"].startswith("refused"), (headers, code, body)
    code, body = request(url + path, good_body, {"content-type": kind, "x-pneuservo-token": token})
    assert code == {"api/stop": 409, "api/open": 200}.get(path, 400), body  # no such run; opened; not a log


def test_bad_paths_bodies_and_frames_are_a_400_or_a_clean_close_never_a_traceback(view):
    import websockets

    proc, url, _, _ = view
    token = view_token(url)
    for bad, why in (({"path": "sim/a\0b.parquet"}, "NUL"), ({"path": "a" * 5000 + ".parquet"}, "characters"),
                     ({"path": "x" * 300 + "/a.parquet"}, "255 bytes"), ({"path": ["sim"]}, "string"),
                     ({"path": 12}, "string"), ({"path": None}, "string"), ({}, "expected a JSON body")):
        code, body = post_json(url + "api/open", bad, token)
        assert code == 400 and why in body["error"], (bad, body)
    headers = {"content-type": "application/json", "x-pneuservo-token": token}
    for raw_body in (b"[" * 30_000 + b"]" * 30_000, b'{"path": "\xff\xfe"', b"[1, 2]", b"{"):
        for route in ("api/open", "api/stop"):
            code, _ = request(url + route, raw_body, headers)
            assert code == 400, (route, raw_body[:20])
    assert request(url + "api/open", b"{" + b" " * 70_000 + b"}", headers)[0] == 413

    async def frames():
        codes = []
        for frame in (b"\x00\x01binary", "[" * 20_000 + "]" * 20_000, "not json"):
            async with websockets.connect(url.replace("http", "ws") + f"ws?token={token}", open_timeout=30) as ws:
                await ws.send(frame)
                try:
                    while True:
                        await asyncio.wait_for(ws.recv(), 30)
                except websockets.ConnectionClosed as exc:
                    codes.append(exc.rcvd.code if exc.rcvd else None)
        return codes

    assert asyncio.run(frames()) == [1003, 1007, 1007]
    get_json(url + "api/info")  # still serving
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr


def _bomb_parquet(rows: int) -> bytes:
    buf = io.BytesIO()
    pq.write_table(pa.table({"t": np.zeros(rows), "x": np.zeros(rows)}), buf, compression="zstd")
    return buf.getvalue()


def _bomb_stream(rows: int) -> bytes:
    sink = pa.BufferOutputStream()
    table = pa.table({"k": np.zeros(rows), "x": np.zeros(rows)})
    with ipc.new_stream(sink, table.schema, options=ipc.IpcWriteOptions(compression="zstd")) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


@pytest.mark.parametrize("make, name", [(_bomb_parquet, "bomb.parquet"), (_bomb_stream, "bomb.arrows")])
def test_a_decompression_bomb_is_refused_from_its_metadata_before_it_is_decoded(view, monkeypatch, make, name):
    from pneuservo.view import replay

    rows = 2_000_000  # 32 MB of float64 once decoded, a few kB in the file
    data = make(rows)
    assert len(data) < rows * 16 / 100
    # in this process: refused without the readers being called
    def never(*args, **kwargs):
        raise AssertionError("the file was decoded")

    monkeypatch.setattr(replay, "_from_result", never)
    monkeypatch.setattr(replay, "_from_stream", never)
    with pytest.raises(replay.LogTooLarge, match=f"{rows:,} rows.*more than the 16 MB"):
        replay.load_log_bytes(data, name, MAX_LOG_MB << 20)
    assert replay.decoded_size(pa.BufferReader(data), name)[0] == rows
    # and by the view: a 413 naming the limit, nothing held
    proc, url, _, _ = view
    held = get_json(url + "api/info")["open_logs"]["count"]
    code, body = request(url + f"api/upload?name={name}", data, {"content-type": "application/octet-stream",
                                                                  "x-pneuservo-token": view_token(url)})
    assert code == 413 and "--max-log-mb" in json.loads(body)["error"] and "16 MB" in json.loads(body)["error"]
    assert get_json(url + "api/info")["open_logs"]["count"] == held


def test_the_logs_held_for_replay_stay_within_their_total_cap(logs):
    from pneuservo.view.replay import LogTooLarge, load_log
    from pneuservo.view.server import ViewOptions, ViewServer

    one = load_log(logs / "sim" / "position_short.parquet")
    server = ViewServer(ViewOptions(logs=logs, max_held_bytes=int(2.5 * one.nbytes)), lambda level, text: None)
    ids = [server._keep(f"log{i}", load_log(logs / "sim" / "position_short.parquet")) for i in range(5)]
    assert list(server.logs) == ids[-2:] and server.held_bytes <= 2.5 * one.nbytes  # the oldest let go
    server.preloaded = list(server.logs)  # the command line's logs are never let go: a third one does not fit
    with pytest.raises(LogTooLarge, match="--max-held-mb"):
        server._keep("log5", one)


def test_a_spoofed_hello_registers_no_run_and_cannot_make_the_view_serve_a_file(view, logs):
    proc, url, feed_port, _ = view
    outside = logs / "rt" / "position_short.arrows"  # a pneuservo log outside the view's logs folder
    body = {"title": "spoofed run", "source": "run", "columns": ["k"], "stream": str(outside), "pid": 1}
    sock = __import__("socket").socket(__import__("socket").AF_INET, __import__("socket").SOCK_DGRAM)
    unsigned_v1 = feed.HEADER.pack(feed.MAGIC, 1, feed.HELLO, 0, 77) + json.dumps(body).encode()
    unsigned_v2 = feed.HEADER.pack(feed.MAGIC, feed.VERSION, feed.HELLO, 0, 77) + json.dumps(body).encode() + bytes(32)
    other_key = feed.pack_json(feed.HELLO, 78, body, key=b"another user's key......".ljust(32, b"."))
    for packet in (unsigned_v1, unsigned_v2, other_key):
        sock.sendto(packet, ("127.0.0.1", feed_port))
    sock.close()
    run = FakeRun(feed_port, title="signed run after the spoofed ones")  # sent after them: listed after them
    try:
        wait_until(lambda: session_of(url, run.hello_body["title"]), 30, "the signed run is listed")
        titles = [s["title"] for s in get_json(url + "api/sessions")["sessions"]]
        assert "spoofed run" not in titles
        for sid in ("000000000000004d", "000000000000004e"):  # the spoofed nonces as the ids they used to be
            assert request(url + f"api/download/{sid}")[0] == 404
        proc.wait_for("ignored a feed datagram", stream="stderr", timeout=30)
    finally:
        run.close()


def test_a_stop_reaches_the_run_signed_with_who_pressed_it_and_pages_never_see_the_nonce(view):
    import websockets

    proc, url, feed_port, _ = view
    run = FakeRun(feed_port, title="run to stop")
    try:
        st = wait_until(lambda: session_of(url, "run to stop"), 30, "the run is listed")
        token = view_token(url)
        nonce_hex = f"{run.nonce:016x}"

        async def ws_text():
            async with websockets.connect(url.replace("http", "ws") + f"ws?token={token}", open_timeout=30) as ws:
                first = await asyncio.wait_for(ws.recv(), 30)
                await ws.send(json.dumps({"type": "subscribe", "session": st["session"]}))
                return first + await asyncio.wait_for(ws.recv(), 30)

        seen = request(url + "api/sessions")[1].decode() + asyncio.run(ws_text())
        assert st["session"] != nonce_hex and nonce_hex not in seen and str(run.nonce) not in seen
        code, body = request(url + "api/stop", json.dumps({"session": st["session"]}).encode(),
                             {"content-type": "application/json", "x-pneuservo-token": token,
                              "user-agent": "pneuservo-test-agent/1.0"})
        assert code == 200 and json.loads(body)["via"] == "feed"
        stop = run.stops[0]  # signed (FakeRun checked it) and quoting the run's nonce
        assert "pneuservo-test-agent/1.0" in stop["by"] and "127.0.0.1" in stop["by"]
        proc.wait_for("pneuservo-test-agent/1.0", stream="stderr", timeout=30)
    finally:
        run.close()


def test_a_run_obeys_only_a_signed_stop_and_says_who_asked_for_it(tmp_path):
    script = """
import socket, time
from pneuservo.rt import feed
pub = feed.FeedPublisher("127.0.0.1", 9, 4242, {"title": "t"}, ["k"], 10)
view = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
addr = ("127.0.0.1", pub.sock.getsockname()[1])
body = b'{"by": "page at 127.0.0.1:5, a browser"}'
view.sendto(feed.HEADER.pack(feed.MAGIC, feed.VERSION, feed.STOP, 0, 4242) + body + bytes(32), addr)
view.sendto(feed.pack_json(feed.STOP, 4242, {"by": "x"}, key=b"o" * 32), addr)
view.sendto(feed.pack_json(feed.STOP, 4243, {"by": "another run's nonce"}), addr)
view.sendto(feed.pack_json(feed.STOP, 4242, {"by": "page at 127.0.0.1:5, a browser"}), addr)
got = None
for _ in range(2000):
    got = pub.poll_stop()
    if got:
        break
    time.sleep(0.01)
print("GOT", got["by"], len(pub.stop_requests))
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert "GOT page at 127.0.0.1:5, a browser 1" in r.stdout, r.stderr
    assert "stop requested from pneuservo view (page at 127.0.0.1:5, a browser" in r.stderr


def test_the_lamp_says_run_gone_when_a_run_dies_without_an_outcome_and_feed_lost_while_it_is_silent(view):
    _, url, feed_port, _ = view
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    killed = FakeRun(feed_port, title="run killed", pid=sleeper.pid)
    silent = FakeRun(feed_port, title="run gone silent")
    safe = FakeRun(feed_port, title="run in safe state", safe=1.0)
    try:
        for title, lamp in (("run killed", "running"), ("run in safe state", "safe")):
            wait_until(lambda t=title, want=lamp: (session_of(url, t) or {}).get("lamp") == want, 30, f"{title}: {lamp}")
        killed.end()  # the log writer's END, then the process dies before its OUTCOME
        sleeper.kill()
        sleeper.wait()
        silent.silence()
        gone = wait_until(lambda: (s := session_of(url, "run killed")) and s["lamp"] == "gone" and s, 30, "RUN GONE")
        assert gone["lamp_text"] == "RUN GONE — valve state unknown" and f"process {sleeper.pid} is gone" in gone["notice"]
        assert not gone["can_stop"]
        lost = wait_until(lambda: (s := session_of(url, "run gone silent")) and s["lamp"] == "lost" and s, 30,
                          "FEED LOST")
        assert lost["lamp_text"] == "FEED LOST — valve state unknown" and lost["age"] >= 3.0
        listed = {s["title"]: s for s in get_json(url + "api/sessions")["sessions"]}
        assert listed["run killed"]["pid"] == sleeper.pid and listed["run killed"]["started"] > 0
    finally:
        for r in (killed, silent, safe):
            r.close()
        sleeper.kill()


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root to act as another user")
def test_a_process_of_another_user_of_this_machine_is_refused(view, root, tmp_path):
    python = shutil.which("python3", path="/usr/bin:/bin")  # the system's: another user may not read this venv
    if python is None:
        pytest.skip("no system python3 for the other user")

    def as_nobody(url: str) -> str:
        script = ("import urllib.request, urllib.error\n"
                  f"try:\n    urllib.request.urlopen({url!r} + 'api/sessions', timeout=30); print('open')\n"
                  "except urllib.error.HTTPError as e:\n    print(e.code)\n")
        r = subprocess.run([python, "-I", "-c", script], capture_output=True, text=True, timeout=60,
                           preexec_fn=lambda: os.setuid(65534), cwd="/", env={"PATH": "/usr/bin:/bin"})
        return r.stdout.strip() or r.stderr

    _, url, _, _ = view
    assert as_nobody(url) == "403"
    assert request(url + "api/sessions")[0] == 200  # this user's own request
    other, other_url, _ = start_view(tmp_path, "--allow-other-users", logs=root)
    try:
        assert as_nobody(other_url) == "open"
    finally:
        other.stop()


def test_commands_and_server_agree_on_the_limits():
    from pneuservo.cli import view as command
    from pneuservo.view import server

    assert (command.MAX_LOG_MB, command.MAX_HELD_MB) == (server.MAX_LOG_MB, server.MAX_HELD_MB)
