"""The whole documented chain (:func:`transfer.chain.run_chain`) on each plant of this folder, shortened.

excitation → the two programmes recorded through ``run --io`` → ``identify`` → ``tune --rig`` the
fitted rig → ``calibrate --io`` → commissioning (``tune --io --gains``) → the four position
scenarios with the shipped, the tuned and the commissioned gains. The short programmes and a few
trials keep it to tens of seconds per plant; the full-length chain is ``pneuservo bench
--transfer tests/transfer`` (docs/performance.md), and its figures are in docs/tuning.md.

What must hold on a rig whose physics are not pneuservo's, whatever the model's quality: every
step runs (a run may end in the runtime's safe state, exit 3); identify says how good its model
is and tune passes a poor verdict on; every tuned run is compared with tune's prediction (and says
when that prediction comes from a model not good enough to tune on); and
the commissioned gains are, on every scenario (commissioning measures each on its set-up: the
sines on the plant as it stands, the loads on the plant carrying them), nowhere worse than the
shipped gains by more than 10 % and chatter no more where the shipped run did not saturate (the
rule of ``pneuservo.tuning.commission.commission_objections``; the plants are seeded: a run repeats the
commissioning's measurement exactly).
"""

from pathlib import Path

import pytest

from pneuservo.tuning.objective import REFERENCE_SATURATION_MAX
from transfer import chain, rig_a, rig_b, rig_c


@pytest.mark.slow
@pytest.mark.parametrize("module", [rig_a, rig_b, rig_c], ids=["A", "B", "C"])
def test_the_whole_chain_on_a_plant_that_is_not_pneuservos(tmp_path, module):
    options = {"seed": 1}
    target = f"{Path(module.__file__).resolve()}:make_plant"
    res = chain.run_chain(target, options, chain.known_rig(module.make_plant(**options)), tmp_path, short=True,
                          tune_trials=8, commission_trials=3, stop_on_failure=False,
                          tune_args=("--prediction-rigs", "5"))  # shortened: 5 rigs of prediction, not 17
    assert all(f["command"][1] == "run" and f["exit_code"] == 3 for f in res["failures"]), res["failures"]
    verdict = res["identify"]["verdict"]
    assert verdict["level"] in ("good", "usable", "not good enough")
    warnings = res["tune"]["summary"].get("warnings") or []
    assert (not verdict["tunable"]) == any("not good enough" in w for w in warnings), warnings
    assert set(res["runs"]) == set(chain.SCENARIOS)
    assert res["tune"]["prediction"]["model_verdict"] == verdict["level"]
    for name, row in res["runs"].items():
        if row["tuned"] is not None:
            assert row["tuned"]["prediction_verdict"] in ("inside", "above", "below"), (name, row["tuned"])
            # a model not good enough to tune on predicts no bound, and the run's line says so
            assert ("not good enough to tune on" in row["tuned"]["prediction_line"]) == (not verdict["tunable"])
            # the model study's loaded run starts m̂ at the fitted rig's bare mass, the set-up (its rig file stating
            # the payload) at mass plus payload: the line says the range is for another start
            said = "predicted with the mass estimate starting at" in row["tuned"]["prediction_line"]
            assert said == (name == "position_loaded"), (name, row["tuned"]["prediction_line"])
    assert res["commission"] is not None and len(res["commission"]["per_scenario"]) == len(chain.SCENARIOS)
    for name in chain.SCENARIOS:
        shipped, kept = res["runs"][name]["default"], res["runs"][name]["commissioned"]
        if shipped is None:  # the shipped gains tripped a limit: nothing to be worse than
            continue
        assert kept is not None, name
        assert kept["rms_mm"] <= 1.10 * shipped["rms_mm"], (name, kept, shipped)
        if shipped["saturation"] <= REFERENCE_SATURATION_MAX:  # a saturating run's chatter measures no smooth run
            assert kept["chatter"] <= shipped["chatter"], (name, kept, shipped)
