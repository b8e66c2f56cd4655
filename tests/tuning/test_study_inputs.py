"""What ``tune`` is handed before a study opens: the seed, the storage file, the Dask scheduler, and a
journal left by a killed run (its lock, a trial asked but never owned).

A refused input is one line naming the option and what is allowed, exit code 2, and nothing is
written: no output folder, no journal, and a file given as ``--storage`` keeps its bytes.
"""

import os
import socket

import optuna
import pytest

from cli_runner import run_cli
from pneuservo.params import ParameterError
from pneuservo.tuning import storage
from pneuservo.tuning import study as study_mod
from pneuservo.tuning.space import Dimension
from pneuservo.tuning.study import MAX_SEED, StudyConfig, check_journal, open_storage, run_study

SPACE = (Dimension("k", "gains", 0.1, 100.0), Dimension("lam", "gains", 1.0, 1000.0))


def _bowl(pairs):
    import math

    return {t: (math.log(o["apc"]["gains"]["k"] / 3.0) ** 2, []) for t, o in pairs}


class _Obj:
    controller = "apc"
    simulated_seconds_per_trial = 0.0


def _refused(res, *words):
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith("error:") and res.stderr.count("\n") == 1, res.stderr
    assert "Traceback" not in res.output
    for w in words:
        assert w in res.stderr, (w, res.stderr)


def test_a_seed_beyond_32_bits_is_refused_before_anything_is_written(tmp_path):
    for seed in (str(2**64), str(MAX_SEED + 1)):
        res = run_cli(["tune", "--seed", seed, "--trials", "2", "--out", tmp_path / "o"])
        _refused(res, "--seed", str(MAX_SEED))
    assert not (tmp_path / "o").exists()
    with pytest.raises(ParameterError, match="--seed"):
        StudyConfig(seed=MAX_SEED + 1)


NOT_JOURNALS = {
    "garbage": b"{bad}\n",
    "png": b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4,
    "toml": b"[rig]\nname = 'mine'\n",
    "half-written last line": b'{"op_code":0,"worker_id":"w","study_name":"s","directions":[1]}\n{"op_code":4,"wo',
    "json without op_code": b'{"a": 1}\n',
    "a trial before any study": b'{"op_code":4,"worker_id":"w","study_id":0}\n',
    "no line break": b"x" * 5000,
}


@pytest.mark.parametrize("kind", sorted(NOT_JOURNALS))
def test_a_storage_file_that_is_not_a_journal_is_refused_and_left_untouched(tmp_path, kind):
    path = tmp_path / "j.log"
    path.write_bytes(NOT_JOURNALS[kind])
    res = run_cli(["tune", "--storage", path, "--trials", "2", "--out", tmp_path / "o"])
    _refused(res, "--storage", "j.log")
    assert path.read_bytes() == NOT_JOURNALS[kind]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["j.log"]  # no lock, no output folder
    with pytest.raises(ParameterError):
        open_storage(str(path))  # the API refuses it too
    assert path.read_bytes() == NOT_JOURNALS[kind]


def test_a_device_or_fifo_as_storage_is_refused_without_reading_it(tmp_path):
    fifo = tmp_path / "f.log"
    os.mkfifo(fifo)
    for path in ("/dev/zero", str(fifo)):
        res = run_cli(["tune", "--storage", path, "--trials", "2", "--out", tmp_path / "o"])
        _refused(res, "--storage", "not a regular file")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["tune_summary.md", "model_rig_set.toml"])
def test_a_storage_that_is_one_of_the_study_s_own_outputs_is_refused(tmp_path, name):
    """The summary written over the journal (with --force) lost the study; without it the study ran to its end."""
    res = run_cli(["tune", "--storage", tmp_path / "o" / name, "--trials", "2", "--out", tmp_path / "o", "--force"])
    _refused(res, "--storage", "one of the files the study writes in --out")
    assert not (tmp_path / "o").exists()


def test_a_model_rig_set_in_the_output_folder_is_refused_before_the_study(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "model_rig_set.toml").write_text("# the user's\n")
    res = run_cli(["tune", "--trials", "2", "--out", tmp_path / "o"])
    _refused(res, "model_rig_set.toml", "already exists")
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["model_rig_set.toml"]


def test_a_journal_of_an_earlier_study_passes_the_check(tmp_path):
    store = str(tmp_path / "study.log")
    run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=2, population=2), evaluate=_bowl)
    check_journal(store)  # no error
    check_journal(str(tmp_path / "new.log"))  # nor for a file still to be made


def _silent_listener():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


@pytest.mark.parametrize("address", ["::::", "tcp://", "tcp://host", "tcp://127.0.0.1:99999", "spark://h:1",
                                     "tcp://127.0.0.1:1", "silent"])
def test_a_bad_or_unreachable_scheduler_is_refused_and_leaves_no_journal(tmp_path, address):
    listener = None
    if address == "silent":  # a port that accepts the connection and never answers as Dask would
        listener = _silent_listener()
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    try:
        res = run_cli(["tune", "--backend", "dask", "--scheduler", address, "--trials", "2", "--out", tmp_path / "o"])
    finally:
        if listener is not None:
            listener.close()
    _refused(res, "--scheduler")
    assert not (tmp_path / "o").exists()


def test_a_lock_left_by_a_killed_process_is_broken_at_once(tmp_path, monkeypatch):
    store = str(tmp_path / "study.log")
    run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=2, population=2), evaluate=_bowl)
    dead = os.fork()
    if dead == 0:
        os._exit(0)
    os.waitpid(dead, 0)
    (tmp_path / "study.log.lock").write_text(f"{socket.gethostname()}:{dead}")

    def no_waiting(seconds):
        raise AssertionError("waited for a lock whose holder is dead")

    monkeypatch.setattr(storage._OwnedLock, "_wait", staticmethod(no_waiting))
    lock = storage._OwnedLock(store)
    assert lock.acquire()
    assert (tmp_path / "study.log.lock").read_text() == f"{socket.gethostname()}:{os.getpid()}"
    lock.release()
    monkeypatch.undo()
    out = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=4, population=2), evaluate=_bowl)
    assert out.trials_done == 4 and not (tmp_path / "study.log.lock").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".broken", ".pneuservo-tmp"))]


def test_a_live_holder_keeps_its_lock(tmp_path):
    lock = storage._OwnedLock(str(tmp_path / "j.log"))
    (tmp_path / "j.log.lock").write_text(f"{socket.gethostname()}:{os.getpid()}")
    assert lock._holder() == f"{socket.gethostname()}:{os.getpid()}"
    lock._break(f"{socket.gethostname()}:1")  # judged another holder: the lock is put back
    assert (tmp_path / "j.log.lock").read_text() == f"{socket.gethostname()}:{os.getpid()}"


@pytest.mark.parametrize("budget", [3, 8])
def test_a_trial_asked_but_never_owned_does_not_eat_the_budget(tmp_path, monkeypatch, budget):
    """A process killed between asking a trial and writing its owner leaves a running trial no one
    will finish; the resumed study must still end at exactly its budget."""
    store = str(tmp_path / "study.log")
    run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=2, population=2), evaluate=_bowl)
    st = optuna.load_study(study_name="s", storage=open_storage(store))
    orphan = st.ask(study_mod._distributions(SPACE))  # no owner attribute: the kill came right after the ask
    monkeypatch.setattr(study_mod, "OWNERLESS_GRACE", 0.0)
    out = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=budget, population=2), evaluate=_bowl)
    trials = optuna.load_study(study_name="s", storage=open_storage(store)).get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert out.trials_done == budget and len(complete) == budget
    assert not [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
    assert [t for t in trials if t.number == orphan.number][0].user_attrs.get("requeued")


def test_a_journal_without_trials_is_removed_and_one_with_trials_kept(tmp_path):
    from pneuservo.tuning.study import remove_unused_journal

    empty, used = str(tmp_path / "empty.log"), str(tmp_path / "used.log")
    optuna.create_study(study_name="s", storage=open_storage(empty))
    run_study(_Obj(), SPACE, StudyConfig(name="s", storage=used, trials=2, population=2), evaluate=_bowl)
    assert remove_unused_journal(empty) and not os.path.exists(empty)
    assert not remove_unused_journal(used) and os.path.exists(used)


_KILLED_STUDY = """
import math, sys, time
from pneuservo.tuning.space import Dimension
from pneuservo.tuning.study import StudyConfig, run_study

SPACE = (Dimension("k", "gains", 0.1, 100.0), Dimension("lam", "gains", 1.0, 1000.0))

class Obj:
    controller = "apc"
    simulated_seconds_per_trial = 0.0

def bowl(pairs):
    time.sleep(0.002)
    return {t: (math.log(o["apc"]["gains"]["k"] / 3.0) ** 2, []) for t, o in pairs}

print("START", flush=True)
run_study(Obj(), SPACE, StudyConfig(name="s", storage=sys.argv[1], trials=int(sys.argv[2]), population=4),
          evaluate=bowl)
"""


@pytest.mark.parametrize("delays", [(0.4, 0.7, 1.1)])
def test_a_study_killed_at_any_moment_resumes_to_exactly_its_budget(tmp_path, monkeypatch, delays):
    """SIGKILL wherever it falls (asking, telling, appending to the journal under its lock), three
    times; the resumed study ends with exactly the budget of finished trials, none left running."""
    import signal
    import subprocess
    import sys
    import time

    store, budget = str(tmp_path / "study.log"), 400
    for delay in delays:
        proc = subprocess.Popen([sys.executable, "-c", _KILLED_STUDY, store, str(budget)], stdout=subprocess.PIPE,
                                text=True)
        assert proc.stdout.readline().strip() == "START"
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    monkeypatch.setattr(study_mod, "OWNERLESS_GRACE", 0.5)
    out = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=budget, population=4),
                    evaluate=_bowl)
    trials = optuna.load_study(study_name="s", storage=open_storage(store)).get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert out.trials_done == budget and len(complete) == budget
    assert not [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
    assert not (tmp_path / "study.log.lock").exists()


def test_a_study_that_fails_while_writing_leaves_its_journal_and_no_gains_file(tmp_path, monkeypatch):
    import errno
    from pathlib import Path

    import pneuservo.files

    small = Path(__file__).resolve().parents[2] / "examples" / "rigs" / "bore16_stroke30.toml"
    args = ["tune", "--rig", small, "--scenario", "position_adaptive", "--trials", "2", "--population", "2",
            "--workers", "1", "--no-compare", "--out", tmp_path / "out"]

    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", "tune_history.png")

    monkeypatch.setattr(pneuservo.files, "save_figure", full_disk)  # after gains.toml is written
    res = run_cli(args)
    assert res.exit_code == 1 and "No space left" in res.stderr and "Traceback" not in res.output, res.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["study.log"]  # the trials kept, no gains.toml
    monkeypatch.undo()
    res = run_cli(args)  # resumes the finished study and writes the whole set
    assert res.exit_code == 0, res.output
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"gains.toml", "tune_history.png", "tune_summary.md", "study.log"} <= names
    assert not [n for n in names if n.startswith(".pneuservo")]
