"""The live feed: datagrams, decimation, and a view's Stop reaching the loop through the runtime's safe-state path."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from pneuservo.rt import feed
from pneuservo.rt.config import FeedIo, IoConfig, SafetyConfig, SimIo
from pneuservo.rt.safety import TripReason
from pneuservo.sim.scenario import Calibration, builtin_scenario
from pneuservo.view import DEFAULT_FEED_PORT


def _listener():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(20.0)  # a guard against a hang, never a timing assertion
    return sock


def test_json_and_rows_datagrams_round_trip_and_bad_ones_are_refused():
    packet = feed.pack_json(feed.HELLO, 12345, {"title": "t", "x": float("nan"), "v": np.float64(2.5)})
    kind, nonce, body = feed.unpack(packet)
    assert (kind, nonce) == (feed.HELLO, 12345)
    assert body == {"title": "t", "x": None, "v": 2.5}  # JSON has no NaN: null
    key = feed.feed_key()

    def head(kind: int) -> bytes:
        return feed.HEADER.pack(feed.MAGIC, feed.VERSION, kind, 0, 1)

    for bad, why in ((b"xx", "shorter"), (b"NOPE" + packet[4:], "magic"), (packet[:4] + b"\x09" + packet[5:], "version"),
                     (feed.sign(key, head(feed.ROWS) + feed.ROWS_HEAD.pack(0, 2, 3) + b"\0" * 8), "2 x 3"),
                     (feed.sign(key, head(feed.HELLO) + b"{not json"), "JSON"),
                     (feed.sign(key, head(feed.HELLO) + b"[" * 100_000 + b"]" * 100_000), "JSON"),
                     (feed.sign(key, head(77)), "kind")):
        with pytest.raises(ValueError, match=why):
            feed.unpack(bad)


def test_a_datagram_not_signed_with_the_feed_key_is_refused_before_it_is_read():
    body = {"title": "spoofed", "stream": "/etc/passwd"}
    unsigned = feed.HEADER.pack(feed.MAGIC, feed.VERSION, feed.HELLO, 0, 1) + json.dumps(body).encode() + bytes(32)
    other_key = feed.pack_json(feed.HELLO, 1, body, key=b"k" * 32)
    tampered = bytearray(feed.pack_json(feed.HELLO, 1, body))
    tampered[20] ^= 1
    for bad in (unsigned, other_key, bytes(tampered)):
        with pytest.raises(feed.FeedAuthError):
            feed.unpack(bad)
    assert feed.unpack(feed.pack_json(feed.HELLO, 1, body))[2] == body


def test_the_feed_key_file_is_made_private_and_a_readable_one_is_refused(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "feed.key"
    monkeypatch.setenv(feed.KEY_FILE_ENV, str(path))
    key = feed.feed_key()
    assert len(key) == 32 and feed.feed_key() == key
    assert path.stat().st_mode & 0o777 == 0o600 and path.parent.stat().st_mode & 0o077 == 0
    other = tmp_path / "open.key"
    other.write_text("ab" * 32)
    other.chmod(0o644)
    with pytest.raises(feed.FeedKeyError, match="other users may read it.*chmod 600"):
        feed.feed_key(other)
    short = tmp_path / "short.key"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(feed.FeedKeyError, match="not a key"):
        feed.feed_key(short)


def test_the_publisher_sends_every_decimated_row_and_answers_only_its_own_stop():
    view = _listener()
    port = view.getsockname()[1]
    names = ["k", "a", "b"]
    pub = feed.FeedPublisher("127.0.0.1", port, 777, {"title": "test"}, names, decimation=10)
    try:
        pub.hello(force=True)
        kind, nonce, hello = feed.unpack(view.recv(65536))
        assert kind == feed.HELLO and nonce == 777 and hello["columns"] == names and hello["decimation"] == 10
        k = np.arange(0, 95, dtype=float)
        pub.rows(np.vstack([k, k * 2.0, -k]))
        kind, _, (seq, rows, cols, payload) = feed.unpack(view.recv(65536))
        block = np.frombuffer(payload, dtype="<f8").reshape(rows, cols)
        assert kind == feed.ROWS and seq == 0 and cols == 3
        assert block[:, 0].tolist() == [0, 10, 20, 30, 40, 50, 60, 70, 80, 90]
        assert np.array_equal(block[:, 1], block[:, 0] * 2.0) and np.array_equal(block[:, 2], -block[:, 0])
        addr = ("127.0.0.1", pub.sock.getsockname()[1])
        view.sendto(feed.pack_json(feed.STOP, 778, {"by": "someone else"}), addr)  # another session's nonce
        view.sendto(b"garbage", addr)
        view.sendto(feed.pack_json(feed.STOP, 777, {"by": "test"}), addr)
        got = None
        for _ in range(200):
            got = got or pub.poll_stop()
            if got:
                break
            threading.Event().wait(0.01)
        assert got is not None and got["by"] == "test" and len(pub.stop_requests) == 1
        kind, nonce, body = feed.unpack(view.recv(65536))
        assert kind == feed.STOP_ACK and nonce == 777 and body["ok"]
        pub.end({"rows": 95})
        kind, _, end = feed.unpack(view.recv(65536))
        assert kind == feed.END and end["rows"] == 95 and end["last"] == [94.0, 188.0, -94.0]
    finally:
        pub.close()
        view.close()


def test_the_feed_host_is_resolved_once_and_one_that_does_not_resolve_is_said(capsys):
    pub = feed.FeedPublisher("localhost", 47999, 1, {}, ["k"], decimation=1)
    try:
        assert pub.target == ("127.0.0.1", 47999)  # each send goes to the address, not to a name looked up again
    finally:
        pub.close()
    with pytest.raises(OSError):
        feed.FeedPublisher("no-such-host.invalid", 47999, 1, {}, ["k"], decimation=1)
    # the resolver's own words after it differ by system (glibc, musl, offline): only the line up to them
    assert capsys.readouterr().err.startswith("warning: live feed off: io.feed.host = 'no-such-host.invalid': "
                                              "cannot resolve 'no-such-host.invalid' (")


def test_a_run_whose_feed_host_does_not_resolve_says_so_and_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    io = tmp_path / "io.toml"
    io.write_text((Path(__file__).resolve().parents[2] / "examples" / "io_sim.toml").read_text()
                  + '\n[io.feed]\nhost = "no-such-host.invalid"\n')
    done = subprocess.run([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io", str(io), "--out",
                           str(tmp_path / "o"), "--set", "calibration=none", "--set", "duration=1", "--set",
                           "metrics_start=0.5", "--no-status"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "warning: live feed off: io.feed.host = 'no-such-host.invalid': cannot resolve" in done.stderr
    assert (tmp_path / "o" / "position_adaptive.parquet").is_file()


def test_decimation_and_the_default_ports_agree():
    assert feed.decimation_for(100.0, 1e-3) == 10
    assert feed.decimation_for(50.0, 1e-3) == 20
    assert feed.decimation_for(5000.0, 1e-3) == 1
    assert FeedIo().port == DEFAULT_FEED_PORT


def test_a_stop_from_the_feed_trips_the_loop_with_both_valves_at_5v_and_a_complete_log(tmp_path):
    """A fake view answers the run's first HELLO with STOP: the loop latches the safe state through its own path."""
    from pneuservo import prepare, run
    from pneuservo.runs import RunOutput
    from pneuservo.sim.logs import open_log, read_stream_table

    view = _listener()
    port = view.getsockname()[1]
    seen: dict[str, object] = {"kinds": []}

    def fake_view():
        while True:
            try:
                data, addr = view.recvfrom(65536)
            except OSError:
                return
            kind, nonce, body = feed.unpack(data)
            seen["kinds"].append(kind)
            if kind == feed.HELLO and "stop_sent" not in seen:
                seen["stop_sent"], seen["hello"] = True, body
                view.sendto(feed.pack_json(feed.STOP, nonce, {"by": "test"}), addr)
            if kind == feed.OUTCOME:
                seen["outcome"] = body
                return

    listener = threading.Thread(target=fake_view, daemon=True)
    listener.start()
    sc = builtin_scenario("position_adaptive").replace(duration=20.0, metrics_start=1.0, calibration=Calibration.NONE)
    io = IoConfig(sim=SimIo(realtime=True), feed=FeedIo(port=port),
                  safety=SafetyConfig(max_consecutive_misses=1_000_000, max_miss_fraction=1.0))
    report = run(prepare(sc, io=io), out=RunOutput(dir=tmp_path, install_signals=False))
    listener.join(20.0)
    view.close()
    trip = report.outcome.trip
    assert trip is not None and trip.reason is TripReason.OPERATOR_STOP and "pneuservo view" in trip.message
    assert report.exit_code == 3 and not report.outcome.completed
    assert report.outcome.samples < sc.duration / 1e-3 / 2  # stopped long before the end
    result = open_log(tmp_path / "position_adaptive.parquet")
    names, _, _, table, complete = read_stream_table(tmp_path / "position_adaptive.arrows")
    assert complete and table.shape[0] == len(result.t) == report.outcome.samples
    after = np.round(result.t / 1e-3) >= trip.index
    assert after.any()  # the post-fault rows (50 ms, fewer if periods were missed) show the valves at 5 V
    assert np.all(result["u1_cmd"][after] == 5.0) and np.all(result["u2_cmd"][after] == 5.0)
    assert np.all(result["safe"][after] == 1.0) and np.all(result["trip"][after] == TripReason.OPERATOR_STOP)
    assert feed.ROWS in seen["kinds"] and feed.END in seen["kinds"]
    assert seen["outcome"]["exit_code"] == 3 and "Stop pressed" in seen["outcome"]["message"]
    # who pressed Stop, as the view saw them, is in the trip, the summary's log, the result's metadata and OUTCOME
    assert "pressed by test, view at 127.0.0.1:" in trip.message
    assert [r["by"] for r in report.summary["log"]["stop_requests"]] == ["test"]
    assert result.metadata["rt"]["log"]["stop_requests"][0]["by"] == "test"
    assert "pressed by test" in result.metadata["rt"]["trip"]["message"]
    assert [r["by"] for r in seen["outcome"]["stop_requests"]] == ["test"]
    # the run's safety limits reach the view (its charts' reference lines)
    assert seen["hello"]["limits"] == {"x": [io.safety.x_min, io.safety.x_max], "p": [io.safety.p_min, io.safety.p_max]}


def test_a_stop_on_the_hil_plant_servers_feed_holds_its_valves_and_trips_the_client(tmp_path):
    """The plant server's own feed: a Stop latches its valves at 5 V and flags its measurements; the client trips."""
    import json

    from pneuservo import prepare, run
    from pneuservo.rt.config import BackendName, TimingConfig, TimingStrategy, UdpIo
    from pneuservo.runs import RunOutput

    from .helpers import start_hil_server, wait_until

    view = _listener()
    port = view.getsockname()[1]
    server, hil_port = start_hil_server(tmp_path, port, "--mode", "lockstep")
    seen: dict[str, object] = {}

    def fake_view():
        while True:
            try:
                data, addr = view.recvfrom(65536)
            except OSError:
                return
            kind, nonce, body = feed.unpack(data)
            if kind == feed.HELLO and body.get("source") == "hil serve" and "hello" not in seen:
                seen["hello"] = body
                view.sendto(feed.pack_json(feed.STOP, nonce, {"by": "test"}), addr)
            if kind == feed.STOP_ACK:
                seen["ack"] = True
            if kind == feed.END:
                seen["end"] = body
                return

    listener = threading.Thread(target=fake_view, daemon=True)
    listener.start()
    try:
        sc = builtin_scenario("position_adaptive").replace(duration=20.0, metrics_start=1.0,
                                                           calibration=Calibration.NONE)
        io = IoConfig(backend=BackendName.UDP, udp=UdpIo(port=hil_port, timeout=0.05),
                      timing=TimingConfig(strategy=TimingStrategy.FREE), feed=FeedIo(enabled=False))
        report = run(prepare(sc, io=io), out=RunOutput(dir=tmp_path / "out", install_signals=False))
        listener.join(20.0)
    finally:
        view.close()
        server.stop()
    trip = report.outcome.trip
    assert trip is not None and trip.reason is TripReason.OPERATOR_STOP and "HIL plant server" in trip.message
    assert seen["hello"]["columns"][0] == "k" and seen.get("ack")
    assert seen["end"]["stop_requests"] and seen["end"]["last"][11] == 1.0  # the 'safe' column of its last row
    files = wait_until(lambda: sorted((tmp_path / "hil_sessions").glob("session-*.json")), 30, "the session summary")
    summary = json.loads(files[-1].read_text())
    assert summary["stopped_from_view"] and summary["valves_held_at_5V"]
    assert np.allclose(summary["last_applied"], 5.0, rtol=0, atol=10.0 / 4095)  # 5 V through the plant's 12-bit DAC
