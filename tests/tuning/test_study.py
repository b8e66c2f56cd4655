"""Studies: determinism, resuming after Ctrl-C and SIGKILL, the budget, shared PostgreSQL studies.

Most tests judge trials with a cheap stand-in for the simulation (``evaluate=``, a smooth bowl
in log space) so that the storage and budget logic is exercised over many trials; the tests
at the end run the real simulated objective.
"""

import math
import os
import signal
import subprocess
import sys
import textwrap

import optuna
import pytest

from pneuservo.params import ParameterError
from pneuservo.plant.rig_params import default_rig
from pneuservo.tuning.objective import FAIL_COST, Objective, row_cost
from pneuservo.tuning.space import Dimension, default_space
from pneuservo.tuning.study import StudyConfig, open_storage, run_study
from pneuservo.tuning.tune import build_objective, start_values

SPACE = (Dimension("k", "gains", 0.1, 100.0), Dimension("lam", "gains", 1.0, 1000.0))


def _bowl(pairs):
    """Cost of each trial: squared log-distance to k = 3, Λ = 200 (the minimum, cost 0)."""
    out = {}
    for trial, over in pairs:
        g = over["apc"]["gains"]
        out[trial] = ((math.log(g["k"] / 3.0)) ** 2 + (math.log(g["lam"] / 200.0)) ** 2, [])
    return out


class _Obj:
    """The objective fields run_study reads when ``evaluate`` stands in for the batch."""

    controller = "apc"
    simulated_seconds_per_trial = 0.0


def _trials(storage, name="s"):
    st = optuna.load_study(study_name=name, storage=open_storage(storage))
    return st.get_trials(deepcopy=False)


def test_same_seed_same_best_and_history():
    a = run_study(_Obj(), SPACE, StudyConfig(trials=40, population=8, seed=5), evaluate=_bowl)
    b = run_study(_Obj(), SPACE, StudyConfig(trials=40, population=8, seed=5), evaluate=_bowl)
    c = run_study(_Obj(), SPACE, StudyConfig(trials=40, population=8, seed=6), evaluate=_bowl)
    assert a.best_values == b.best_values and a.history == b.history
    assert a.history != c.history
    assert a.trials_done == 40 and a.best_cost < 0.5  # the bowl's minimum is found roughly


def test_cmaes_sampler_runs_and_improves_on_the_start():
    out = run_study(_Obj(), SPACE, StudyConfig(trials=48, population=8, seed=1, sampler="cmaes"), evaluate=_bowl,
                    start={"k": 50.0, "lam": 10.0})
    assert out.history[0][1] == pytest.approx(math.log(50 / 3) ** 2 + math.log(10 / 200) ** 2)  # the start first
    assert out.best_cost < 0.1 * out.history[0][1]


def test_journal_resumes_with_every_trial_kept(tmp_path):
    store = str(tmp_path / "study.log")
    first = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=16, population=8), evaluate=_bowl)
    before = [(t.number, t.params, t.value) for t in _trials(store)]
    again = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=16, population=8), evaluate=_bowl)
    assert again.trials_this_run == 0 and again.trials_done == 16  # budget reached: nothing more runs
    more = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=40, population=8), evaluate=_bowl)
    after = [(t.number, t.params, t.value) for t in _trials(store)]
    assert more.trials_this_run == 24 and more.trials_done == 40
    assert after[:16] == before and first.best_cost >= more.best_cost


def test_interrupted_round_is_asked_again_and_costs_no_budget(tmp_path):
    store = str(tmp_path / "study.log")
    calls = {"n": 0}

    def flaky(pairs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return _bowl(pairs)

    with pytest.raises(KeyboardInterrupt):
        run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=24, population=8), evaluate=flaky)
    trials = _trials(store)
    lost = [t for t in trials if t.state == optuna.trial.TrialState.FAIL]
    assert len(lost) == 8 and all(t.user_attrs.get("requeued") for t in lost)
    out = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=24, population=8), evaluate=_bowl)
    complete = [t for t in _trials(store) if t.state == optuna.trial.TrialState.COMPLETE]
    assert out.trials_done == 24 and len(complete) == 24
    done_params = [t.params for t in complete]
    assert all(t.params in done_params for t in lost)  # every interrupted trial was asked again and finished


def test_on_a_real_rig_an_interrupted_trial_counts_against_the_budget(tmp_path):
    store = str(tmp_path / "study.log")
    calls = {"n": 0}

    def flaky(pairs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return _bowl(pairs)

    cfg = StudyConfig(name="s", storage=store, trials=3, population=1)
    with pytest.raises(KeyboardInterrupt):
        run_study(_Obj(), SPACE, cfg, evaluate=flaky, requeue_interrupted=False)
    out = run_study(_Obj(), SPACE, cfg, evaluate=_bowl, requeue_interrupted=False)
    states = [t.state for t in _trials(store)]
    assert len(states) == 3  # never more experiments than the budget: 1 done, 1 interrupted, 1 more
    assert states.count(optuna.trial.TrialState.FAIL) == 1 and out.trials_this_run == 1


_KILLED_WORKER = textwrap.dedent("""
    import sys, time, math
    sys.path.insert(0, {tests!r})
    from test_study import SPACE, _Obj, _bowl
    from pneuservo.tuning.study import StudyConfig, run_study

    def slow(pairs):
        out = _bowl(pairs)
        if any(t >= 8 for t, _ in pairs):
            print("BATCH", flush=True)
            time.sleep(60)  # killed here, mid-batch
        return out

    run_study(_Obj(), SPACE, StudyConfig(name="s", storage={store!r}, trials=24, population=8), evaluate=slow)
""")


def test_sigkill_mid_batch_then_resume_keeps_every_finished_trial(tmp_path):
    store = str(tmp_path / "study.log")
    code = _KILLED_WORKER.format(tests=os.path.dirname(__file__), store=store)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "BATCH"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    trials = _trials(store)
    finished = {t.number: (t.params, t.value) for t in trials if t.state == optuna.trial.TrialState.COMPLETE}
    running = [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
    assert len(finished) == 8 and len(running) == 8  # the first round told, the second asked and killed
    out = run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=24, population=8), evaluate=_bowl)
    after = _trials(store)
    complete = {t.number: (t.params, t.value) for t in after if t.state == optuna.trial.TrialState.COMPLETE}
    assert out.trials_done == 24 and len(complete) == 24
    assert all(complete[n] == v for n, v in finished.items())  # nothing finished was lost or changed
    requeued = [t for t in after if t.user_attrs.get("requeued")]
    assert {t.number for t in requeued} == {t.number for t in running}
    assert all(t.params in [p for p, _ in complete.values()] for t in running)  # their values ran after all


def test_unreachable_database_and_bad_journal_paths_are_one_line(tmp_path):
    with pytest.raises(ParameterError) as exc:
        open_storage("postgresql://nobody:secret@127.0.0.1:1/nothing")
    msg = str(exc.value)
    assert "cannot use the database" in msg and "secret" not in msg and "\n" not in msg
    with pytest.raises(ParameterError, match="does not exist"):
        open_storage(str(tmp_path / "missing" / "study.log"))
    with pytest.raises(ParameterError, match="is a folder"):
        open_storage(str(tmp_path))
    with pytest.raises(ParameterError, match="database driver|cannot use the database"):
        open_storage("mysql://u@127.0.0.1:1/x")
    assert not any(tmp_path.iterdir())  # nothing written


def test_a_study_made_for_other_parameters_is_refused(tmp_path):
    store = str(tmp_path / "study.log")
    run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=2, population=2), evaluate=_bowl)
    other = (Dimension("k", "gains", 0.1, 10.0), SPACE[1])
    with pytest.raises(ParameterError, match="made for other parameters"):
        run_study(_Obj(), other, StudyConfig(name="s", storage=store, trials=4, population=2), evaluate=_bowl)


@pytest.mark.parametrize("field, value", [("trials", 0), ("population", 0), ("population", 2000), ("sampler", "grid"),
                                          ("seed", -1), ("name", " "), ("trials", True)])
def test_bad_study_settings(field, value):
    with pytest.raises(ParameterError):
        StudyConfig(**{field: value})


_PG_WORKER = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_study import SPACE, _Obj, _bowl
    from pneuservo.tuning.study import StudyConfig, run_study
    out = run_study(_Obj(), SPACE, StudyConfig(name="shared", storage={url!r}, trials=48, population=4,
                                                seed={seed}), evaluate=_bowl)
    print(out.trials_this_run)
""")


def test_several_processes_share_one_postgresql_study(postgres_url):
    """Two ``tune`` processes on one study: the budget holds over both, every trial told once."""
    procs = [subprocess.Popen([sys.executable, "-c", _PG_WORKER.format(tests=os.path.dirname(__file__), url=postgres_url,
                                                                       seed=s)], stdout=subprocess.PIPE, text=True)
             for s in (1, 2)]
    ran = [int(p.communicate(timeout=300)[0].strip().splitlines()[-1]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    trials = _trials(postgres_url, "shared")
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 48 and sum(ran) == 48 and min(ran) > 0  # both worked, the budget held over both
    over = [t for t in trials if t.user_attrs.get("over_budget")]
    assert all(t.state == optuna.trial.TrialState.FAIL for t in over)
    assert len({t.number for t in trials}) == len(trials)


def test_run_cost_rules():
    ok = {"finite": True, "rms_norm": 0.01, "chatter": 0.02, "saturation": 0.1}
    assert row_cost(ok) == pytest.approx(0.01 + 0.05 * 0.02 + 0.2 * 0.1)
    assert row_cost({**ok, "finite": False}) == FAIL_COST
    assert row_cost({**ok, "rms_norm": 1.0}) == FAIL_COST  # error as large as the motion: not tracking
    assert row_cost({**ok, "rms_norm": math.nan}) == FAIL_COST
    assert row_cost({}) == FAIL_COST


def test_objective_checks_its_inputs(short_scenario):
    rig = default_rig()
    with pytest.raises(ParameterError, match="weights"):
        Objective("apc", (short_scenario,), (1.0, 2.0), (rig,), (None,))
    with pytest.raises(ParameterError, match="each ≥ 0"):
        Objective("apc", (short_scenario,), (-1.0,), (rig,), (None,))
    with pytest.raises(ParameterError, match="--aggregate"):
        Objective("apc", (short_scenario,), (1.0,), (rig,), (None,), aggregate="max")
    with pytest.raises(ParameterError, match="--percentile"):
        Objective("apc", (short_scenario,), (1.0,), (rig,), (None,), aggregate="percentile", percentile=0)


def test_simulated_study_is_deterministic_and_ranks_bad_gains_low(short_scenario):
    """The real objective: two runs with one seed agree; gains far beyond the boxes cost far more."""
    rig = default_rig()
    obj = build_objective("apc", rig, scenarios=[short_scenario])
    space = default_space("apc", rig)
    start = start_values("apc", rig, space)
    cfg = StudyConfig(trials=8, population=4, seed=3, workers=1)
    a = run_study(obj, space, cfg, start=start)
    b = run_study(obj, space, cfg, start=start)
    assert a.best_values == b.best_values and a.history == b.history
    assert a.history[0][1] < 0.05  # the start (the shipped gains) tracks: ~1 % of p-p
    wild = {d.name: d.hi for d in space} | {"g_f": 1e3, "g_s": 1e5}
    from pneuservo.runs import run
    from pneuservo.tuning.objective import tuning_metrics
    from pneuservo.tuning.space import values_to_overrides

    rows = run(obj.plans(0, values_to_overrides(space, wild)), metrics=tuning_metrics, workers=1).rows
    assert obj.trial_costs(rows)[0][0] > 10 * a.history[0][1]


def test_robust_objective_aggregates_over_sampled_rigs(short_scenario):
    rig = default_rig()
    obj = build_objective("pid", rig, scenarios=[short_scenario], robust=3, aggregate="percentile", percentile=100)
    assert len(obj.rigs) == 3 and obj.calibrations == (None, None, None)
    # run costs 1, 2, 3 × a step a quarter of the lowest RMS limit (1.1 × the starting gains' RMS on each
    # rig): no row rejects the trial, whatever the starting gains track on these rigs
    step = min(min(limits) for limits in obj.rms_limits) / 4
    rows = [{"trial": 0, "rig": r, "scenario": 0, "finite": True, "rms_norm": step * (r + 1), "chatter": 0.0,
             "saturation": 0.0} for r in range(3)]
    assert obj.trial_costs(rows)[0][0] == pytest.approx(3 * step)  # p100 = the worst rig
    mean = build_objective("pid", rig, scenarios=[short_scenario], robust=3)
    assert mean.rms_limits == obj.rms_limits
    assert mean.trial_costs(rows)[0][0] == pytest.approx(2 * step)


def test_dask_workers_evaluate_the_batches_with_the_same_result(short_scenario):
    """A study whose batches go to a Dask cluster tells the same costs as one on local processes."""
    from distributed import LocalCluster

    rig = default_rig()
    obj = build_objective("pid", rig, scenarios=[short_scenario])
    space = default_space("pid", rig)
    local = run_study(obj, space, StudyConfig(trials=6, population=3, seed=2, workers=1))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = run_study(obj, space, StudyConfig(trials=6, population=3, seed=2, backend="dask",
                                                 scheduler=cluster.scheduler_address))
    assert dask.history == local.history and dask.best_values == local.best_values


def _objective(scenario, rig=None, weights=(1.0,), rigs=None, aggregate="mean", percentile=90.0, controller="apc"):
    """A real Objective without calibrations (none is run: ``_bowl`` judges the trials)."""
    rigs = (rig or default_rig(),) if rigs is None else rigs
    return Objective(controller, (scenario,), weights, rigs, (None,) * len(rigs), aggregate, percentile)


def test_a_study_is_refused_for_another_objective_and_resumed_for_the_same(tmp_path, short_scenario):
    """Resuming checks everything a trial's cost depends on, not only the space and the controller."""
    import dataclasses

    from pneuservo.plant.rig_params import load_rig

    store = str(tmp_path / "study.log")
    base = _objective(short_scenario)
    run_study(base, SPACE, StudyConfig(name="s", storage=store, trials=4, population=2), evaluate=_bowl)
    big = load_rig(os.path.join(os.path.dirname(__file__), "..", "..", "examples", "rigs", "bore40_stroke100.toml"))
    two = (default_rig(), big)
    others = {
        "the rig": _objective(short_scenario, rig=big),
        "the scenarios": _objective(dataclasses.replace(short_scenario, duration=4.0)),
        "the weights": _objective(short_scenario, weights=(2.0,)),
        "the controller": _objective(short_scenario, controller="pid"),
    }
    for words, obj in others.items():
        with pytest.raises(ParameterError, match="made for other parameters") as exc:
            run_study(obj, SPACE, StudyConfig(name="s", storage=store, trials=8, population=2), evaluate=_bowl)
        assert words in str(exc.value) and "--storage" in str(exc.value) and "\n" not in str(exc.value)
    # robust mode: the aggregate over the same sampled rigs is part of the objective too
    rstore = str(tmp_path / "robust.log")
    run_study(_objective(short_scenario, rigs=two), SPACE, StudyConfig(name="s", storage=rstore, trials=2,
                                                                       population=2), evaluate=_bowl)
    with pytest.raises(ParameterError, match="robust mode's aggregate"):
        run_study(_objective(short_scenario, rigs=two, aggregate="percentile"), SPACE,
                  StudyConfig(name="s", storage=rstore, trials=4, population=2), evaluate=_bowl)
    # the same inputs (a new but equal objective) resume the study, every trial kept
    again = run_study(_objective(short_scenario), SPACE, StudyConfig(name="s", storage=store, trials=8, population=2),
                      evaluate=_bowl)
    assert again.trials_this_run == 4 and again.trials_done == 8


def test_a_study_without_a_fingerprint_is_refused(tmp_path):
    """A study made before fingerprints were recorded: what it was judged on is unknown."""
    store = str(tmp_path / "study.log")
    old = optuna.create_study(study_name="s", storage=open_storage(store), direction="minimize")
    old.set_user_attr("definition", {"space": [], "controller": "apc"})
    with pytest.raises(ParameterError, match="older pneuservo"):
        run_study(_Obj(), SPACE, StudyConfig(name="s", storage=store, trials=2, population=2), evaluate=_bowl)
