"""``pneuservo view``: bad options, a port in use and a bad log are one red line and exit code 2; the HTTP API's errors."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

import pneuservo.cli.view  # noqa: F401 - registers `view` on the app (cli/__init__ imports it too)
from pneuservo.cli import main


def _view(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pneuservo", "view", *args], capture_output=True, text=True,
                          timeout=timeout, env={"COLUMNS": "400", "PATH": "/usr/bin:/bin"})


def _one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_a_port_in_use_is_one_line_naming_it(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        r = _view("--port", str(port), "--logs", str(tmp_path))
    assert r.returncode == 2
    line = _one_error_line(r.stderr)
    assert f"port {port} on 127.0.0.1 is in use" in line and "--port" in line


@pytest.mark.parametrize("args, why", [
    (["--port", "70000"], "--port 70000: allowed range is [0, 65535]"),
    (["--feed-port", "-1"], "--feed-port -1: allowed range"),
    (["--bind", "192.0.2.1"], "--bind 192.0.2.1: not an address of this machine"),
])
def test_bad_options_are_one_line(tmp_path, args, why):
    r = _view("--port", "0", "--logs", str(tmp_path), *args)
    assert r.returncode == 2 and why in _one_error_line(r.stderr)


def test_a_log_named_on_the_command_line_that_is_not_a_pneuservo_log_is_refused(tmp_path):
    bad = tmp_path / "run.parquet"
    bad.write_text("not a log")
    r = _view("--port", "0", "--logs", str(tmp_path), str(bad))
    assert r.returncode == 2 and f"{bad}: not a pneuservo log" in _one_error_line(r.stderr)
    r = _view("--port", "0", "--logs", str(bad))
    assert r.returncode == 2 and "not a folder" in _one_error_line(r.stderr)


def test_the_pneuservo_app_gives_the_same_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["view", "--port", "0", "--logs", str(tmp_path), str(tmp_path / "missing.parquet")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "missing.parquet: no such file" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_:
        main(["view", "a", "b", "c"])
    assert exit_.value.code == 2 and "at most two" in capsys.readouterr().err


def _request(url: str, body: bytes | None = None, json_body=None, token: str = "",
             kind: str = "application/json") -> tuple[int, bytes]:
    import json

    from .helpers import request

    data = json.dumps(json_body).encode() if json_body is not None else body
    headers = {"content-type": kind, "x-pneuservo-token": token} if data is not None else {}
    return request(url, data, headers)


def test_the_http_api_refuses_what_it_must_with_a_message(logs, tmp_path):
    import json

    from .helpers import start_view, view_token

    proc, url, _ = start_view(tmp_path, logs=logs / "sim")
    try:
        assert _request(url)[0] == 200
        token = view_token(url)
        assert _request(url + "static/vendor/uPlot.iife.min.js")[0] == 200
        assert _request(url + "static/vendor/uPlot.LICENSE")[1].startswith(b"The MIT License")
        code, body = _request(url + "api/open", json_body={"path": "../rt/position_short.parquet"}, token=token)
        assert code == 400 and "outside the logs folder" in json.loads(body)["error"]
        code, body = _request(url + "api/open", json_body={"path": "position_short.parquet"}, token=token)
        meta = json.loads(body)
        assert code == 200 and meta["n"] > 0
        assert len(_request(url + f"api/data/{meta['id']}")[1]) == 8 * meta["n"] * len(meta["keys"])
        assert _request(url + f"api/file/{meta['id']}")[1] == (logs / "sim" / "position_short.parquet").read_bytes()
        code, body = _request(url + "api/upload?name=x.parquet", body=b"PAR1 not really", token=token,
                              kind="application/octet-stream")
        assert code == 400 and json.loads(body)["error"].startswith("x.parquet: not a pneuservo log")
        code, body = _request(url + "api/stop", json_body={"session": "0123"}, token=token)
        assert code == 409 and "no run" in json.loads(body)["message"]
        assert _request(url + "api/stop", body=b"{", token=token)[0] == 400
        assert _request(url + "api/download/nothing")[0] == 404
        assert json.loads(_request(url + "api/info")[1])["warning"] == ""
        # a log deleted after it was opened: its download is a 404 that says so, not a server error
        import shutil

        gone = logs / "sim" / "gone.parquet"
        shutil.copy(logs / "sim" / "position_short.parquet", gone)
        code, body = _request(url + "api/open", json_body={"path": "gone.parquet"}, token=token)
        gone.unlink()
        code, body = _request(url + f"api/file/{json.loads(body)['id']}")
        assert code == 404 and "no longer on the disk" in json.loads(body)["error"]
        # a page's subscribe with a session that is not an id: no session, and the socket stays open
        import asyncio

        import websockets

        async def subscribe_twice():
            async with websockets.connect(url.replace("http", "ws") + f"ws?token={token}") as ws:
                replies = []
                for session in (["x"], None):
                    await ws.send(json.dumps({"type": "subscribe", "session": session}))
                    while True:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
                        if msg.get("type") == "history":
                            replies.append(msg)
                            break
                return replies

        assert [m["session"] for m in asyncio.run(subscribe_twice())] == [None, None]
        proc.wait_for("outside the logs folder", stream="stderr", timeout=30)
    finally:
        proc.stop()
