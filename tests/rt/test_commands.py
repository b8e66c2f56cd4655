"""The runtime's commands (``pneuservo run``, ``calibrate --io``, ``hil serve``, in process): files, messages, exit codes."""

from __future__ import annotations

from pathlib import Path

import pytest

from pneuservo.control import load_calibration
from pneuservo.runs import run
from pneuservo.sim.logs import open_log
from pneuservo.sim.plan import prepare, prepare_learning
from pneuservo.sim.scenario import builtin_scenario

from .helpers import pneuservo
from .test_sim_backend import assert_same_signals

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SHORT = ["--set", "duration=1", "--set", "metrics_start=0.5"]


def test_run_writes_the_result_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", "position_adaptive", "--io", str(EXAMPLES / "io_sim.toml"), "--out", str(out),
            "--set", "calibration=none", *SHORT]
    assert pneuservo(args) == 0
    printed = capsys.readouterr().out
    assert "position_adaptive on sim: 1000 samples" in printed and "RMS error" in printed
    for suffix in (".arrows", ".parquet", "_lateness.png", "_summary.json"):
        assert (out / f"position_adaptive{suffix}").exists()
    import json

    summary = json.loads((out / "position_adaptive_summary.json").read_text())
    assert summary["log"]["writer_exit_code"] == 0 and summary["log"]["complete"]  # it drew the live status too
    assert pneuservo(args) == 2  # the files exist: a one-line user error, nothing overwritten
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert pneuservo([*args, "--force"]) == 0


def test_run_with_learn_calibrates_through_the_runtime_first(tmp_path, capsys):
    """calibration = 'learn' on a simulated backend: the learning run goes through the runtime, then the run;
    both equal the simulated run's own learning and run."""
    out = tmp_path / "out"
    assert pneuservo(["run", "position_adaptive", "--io", str(EXAMPLES / "io_sim.toml"), "--out", str(out),
                 "--no-status", *SHORT]) == 0
    sc = builtin_scenario("position_adaptive").replace(duration=1.0, metrics_start=0.5)
    assert_same_signals(run(prepare(sc)), open_log(out / "position_adaptive.parquet"))
    assert (out / "position_adaptive_learning.parquet").exists()
    assert "learning the deadband first" in capsys.readouterr().out


@pytest.mark.parametrize("args, in_the_way", [
    (["deadband_learning"], "deadband_learning_calibration.toml"),  # written after the 82 s calibration
    (["position_adaptive", *SHORT], "position_adaptive_summary.json"),  # written after the learning run
])
def test_a_file_in_the_way_of_a_later_stage_is_refused_before_anything_runs(tmp_path, capsys, args, in_the_way):
    out = tmp_path / "out"
    out.mkdir()
    (out / in_the_way).write_text("keep")
    assert pneuservo(["run", *args, "--io", str(EXAMPLES / "io_sim.toml"), "--out", str(out), "--no-status"]) == 2
    err = capsys.readouterr().err
    assert in_the_way in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert sorted(f.name for f in out.iterdir()) == [in_the_way] and (out / in_the_way).read_text() == "keep"


def test_the_status_line_ends_in_a_newline_in_a_log_file_or_pipe(tmp_path):
    # Rich ends a live display's last render with a newline only on a terminal: in a pipe that takes both, the
    # summary (stdout) must start on a line of its own after the status (stderr)
    import os
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "pneuservo", "run", "position_adaptive", "--io",
                           str(EXAMPLES / "io_sim.toml"), "--out", str(tmp_path / "o"), "--set", "calibration=none",
                           *SHORT], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600,
                          env={k: v for k, v in os.environ.items() if k != "COLUMNS"})  # a width the user set wins
    assert done.returncode == 0, done.stdout
    lines = done.stdout.splitlines()
    status = next(i for i, line in enumerate(lines) if " t =    1.00 / 1.00 s " in line)
    assert lines[status].rstrip().endswith("running"), lines[status]  # one line, not wrapped at 80 columns
    assert lines[status + 1].startswith("position_adaptive on sim: 1000 samples in "), lines[status:status + 2]


def test_a_folder_that_cannot_be_written_is_refused_before_anything_runs(tmp_path, capsys, monkeypatch):
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)  # the folder's write probe fails, as in a read-only folder
    out = tmp_path / "out"
    out.mkdir()
    assert pneuservo(["run", "position_adaptive", "--io", str(EXAMPLES / "io_sim.toml"), "--out", str(out),
                 "--set", "calibration=none", "--no-status", *SHORT]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}: cannot write files there (Operation not permitted)" in err
    assert len(err.strip().splitlines()) == 1 and not any(out.iterdir())


def test_learn_on_real_hardware_needs_a_calibration_file(tmp_path, capsys):
    code = pneuservo(["run", "position_adaptive", "--io", str(EXAMPLES / "io_nidaqmx_usb6211.toml"), "--out",
                 str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "pneuservo calibrate --io" in err and "--calibration FILE" in err


def test_calibrate_writes_the_learned_deadband(tmp_path, capsys):
    target = tmp_path / "cal" / "deadband.toml"
    assert pneuservo(["calibrate", "--io", str(EXAMPLES / "io_sim.toml"), "--out", str(target), "--no-status"]) == 0
    cal = load_calibration(target)
    expected = run(prepare_learning()).final.calibration
    assert cal.valve1 == expected.valve1 and cal.valve2 == expected.valve2
    assert (tmp_path / "cal" / "deadband_learning.parquet").exists()
    assert f"wrote {target}" in capsys.readouterr().out


def test_a_trip_ends_with_its_exit_code_and_message(tmp_path, capsys):
    io = tmp_path / "io.toml"
    io.write_text('[io]\nbackend = "sim"\n[io.safety]\nx_max = 0.035\n')
    code = pneuservo(["run", "position_adaptive", "--io", str(io), "--out", str(tmp_path / "out"), "--no-status",
                 "--set", "calibration=none", *SHORT])
    assert code == 3
    err = capsys.readouterr().err
    assert "run stopped: safe state (both valves at 5 V)" in err and "outside the limits" in err
    result = open_log(tmp_path / "out" / "position_adaptive.parquet")
    assert result["u1_cmd"][-1] == 5.0 and result.metadata["rt"]["trip"]["reason"] == "position_limit"


@pytest.mark.parametrize("args, words", [
    (["run", "position_adaptive", "--io", "missing.toml"], "no such I/O configuration file"),
    (["run", "no_such_scenario", "--io", str(EXAMPLES / "io_sim.toml")], "no built-in scenario"),
    (["hil", "serve", "--mode", "sometimes", "--port", "0"], "allowed values are 'lockstep', 'free'"),
    (["hil", "serve", "--fault", "explode@3", "--port", "0"], "fault rule 'explode@3'"),
    (["hil", "serve", "--fault", "drop@3:2:5", "--port", "0"],
     "fault rule 'drop@3:2:5': drop takes no value (only delay and out_of_range do); expected drop@start[:count]"),
    (["hil", "serve", "--rt", "--port", "0"], "--rt: applies to --mode free (a lockstep plant advances one period"),
    (["calibrate", "--no-status"], "--status/--no-status: only with --io"),  # the runtime's options, not the simulation's
    (["calibrate", "--rt"], "--rt/--no-rt: only with --io"),
])
def test_user_errors_are_one_red_line(tmp_path, capsys, args, words, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert pneuservo(args) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
    assert not list(Path(tmp_path).glob("out"))  # nothing written


def test_hil_serve_refuses_a_log_folder_it_cannot_write_at_start(tmp_path, capsys):
    # before serving: not silently, when the first session's summary cannot be written
    blocker = tmp_path / "a_file"
    blocker.write_text("keep")
    assert pneuservo(["hil", "serve", "--port", "0", "--log-dir", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and len(err.strip().splitlines()) == 1
    assert blocker.read_text() == "keep"


def _dead_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    return port


def test_a_udp_run_to_a_host_that_does_not_resolve_leaves_no_folder(tmp_path, capsys):
    io = tmp_path / "io.toml"
    io.write_text('[io]\nbackend = "udp"\n[io.udp]\nhost = "no.such.host.invalid"\n')
    out = tmp_path / "out" / "deeper"
    assert pneuservo(["run", "position_adaptive", "--io", str(io), "--out", str(out), "--set", "calibration=none",
                      "--no-status"]) == 2
    assert "io.udp.host = 'no.such.host.invalid': cannot resolve" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_udp_run_to_an_ipv6_address_says_the_link_is_ipv4(tmp_path, capsys):
    io = tmp_path / "io.toml"
    io.write_text('[io]\nbackend = "udp"\n[io.udp]\nhost = "::1"\n')
    assert pneuservo(["run", "position_adaptive", "--io", str(io), "--out", str(tmp_path / "out"), "--set",
                      "calibration=none", "--no-status"]) == 2
    assert ("io.udp.host = '::1': ::1 is an IPv6 address; the UDP links run over IPv4: give an IPv4 address or a host "
            "name") in capsys.readouterr().err


def test_a_udp_run_without_a_server_writes_nothing_and_says_why_in_one_line(tmp_path, capsys):
    io = tmp_path / "io.toml"
    io.write_text(f'[io]\nbackend = "udp"\n[io.udp]\nport = {_dead_port()}\nconnect_timeout = 0.5\n')
    out = tmp_path / "out"
    assert pneuservo(["run", "position_adaptive", "--io", str(io), "--out", str(out), "--set", "calibration=none",
                 "--no-status"]) == 1
    captured = capsys.readouterr()
    assert not out.exists()  # no 0-row log, no summary of NaNs, not the folder made for them
    assert "nan" not in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "did not start" in err[0] and "no HIL plant server at" in err[0]


@pytest.mark.parametrize("args, words", [
    (["--host", ""], "--host '': expected an address to listen on"),
    (["--host", "  "], "expected an address to listen on"),
    (["--watchdog", "0"], "--watchdog 0: allowed range is [1, 100000] periods"),
    (["--watchdog", "100001"], "--watchdog 100001: allowed range is [1, 100000] periods"),
    (["--port", "70000"], "--port 70000"),
])
def test_hil_serve_bad_options_are_one_line_and_exit_2(capsys, args, words):
    assert pneuservo(["hil", "serve", "--port", "0", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_a_set_reference_is_run_as_given_on_another_rig(tmp_path):
    """On the 40 mm / 100 mm example rig a catalogue scenario moves to the stroke (its 1 Hz sine: 19.7 mm
    amplitude about mid-stroke); `--set reference.amplitude=0.01` is the user's own figure and stays 10 mm."""
    io = tmp_path / "io.toml"
    io.write_text(f'[io]\nbackend = "sim"\nrig = "{EXAMPLES / "rigs" / "bore40_stroke100.toml"}"\n'
                  '[io.sim]\nrealtime = false\n[io.safety]\nx_max = 0.102\n')
    for label, extra in (("moved", []), ("set", ["--set", "reference.amplitude=0.01"])):
        out = tmp_path / label
        assert pneuservo(["run", "position_adaptive", "--io", str(io), "--out", str(out), "--set", "calibration=none",
                     "--no-status", *SHORT, *extra]) == 0
        x_d = open_log(out / "position_adaptive.parquet")["x_d"]
        half = 0.5 * (x_d.max() - x_d.min())
        offset = 0.5 * (x_d.max() + x_d.min())
        assert offset == pytest.approx(0.05, abs=1e-4)  # mid-stroke of the 100 mm rig either way
        assert half == pytest.approx(0.01 if label == "set" else 0.019 * 100 / 50.8, rel=1e-3)
