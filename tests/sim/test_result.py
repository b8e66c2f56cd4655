"""Results: Parquet round trip with metadata, CSV, no silent overwrite, clear errors."""

import numpy as np
import pytest

from pneuservo.files import OutputExistsError
from pneuservo.sim.logs import open_log
from pneuservo.sim.result import SimResult


def _result():
    t = np.arange(5) * 1e-3
    return SimResult(t, {"x": np.linspace(0, 1, 5), "p1": np.full(5, 3e5)}, {"x": "m", "p1": "Pa"},
                     {"scenario": {"name": "demo"}, "seed": 3})


def test_parquet_round_trip(tmp_path):
    res = _result()
    path = res.save(tmp_path / "r.parquet")
    back = open_log(path)
    assert np.array_equal(back.t, res.t)
    assert np.array_equal(back["x"], res["x"])
    assert back.units == res.units
    assert back.metadata == res.metadata


def test_pandas_reads_the_file(tmp_path):
    pd = pytest.importorskip("pandas")
    path = _result().save(tmp_path / "r.parquet")
    df = pd.read_parquet(path)
    assert list(df.columns) == ["t", "x", "p1"]


def test_no_silent_overwrite(tmp_path):
    res = _result()
    path = res.save(tmp_path / "r.parquet")
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        res.save(path)
    with pytest.raises(OutputExistsError):
        res.to_csv(tmp_path / "r.parquet")
    assert path.read_bytes() == before
    res.save(path, overwrite=True)


def test_csv_has_units(tmp_path):
    path = _result().to_csv(tmp_path / "r.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "t [s],x [m],p1 [Pa]"
    assert len(lines) == 6


def test_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(ValueError, match="not a readable"):
        open_log(bad)
    with pytest.raises(FileNotFoundError):
        open_log(tmp_path / "none.parquet")


def test_signal_length_and_unit_checked():
    with pytest.raises(ValueError, match="samples"):
        SimResult(np.arange(3.0), {"x": np.zeros(2)}, {"x": "m"})
    with pytest.raises(ValueError, match="unit"):
        SimResult(np.arange(3.0), {"x": np.zeros(3)}, {})


def test_plot_returns_figure():
    res = _result()
    res.signals.update(u1=np.zeros(5), u2=np.zeros(5))
    res.units.update(u1="V", u2="V")
    fig, axes = res.plot()
    assert len(axes) >= 1
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_a_lazy_signal_whose_maker_failed_stays_readable_once_its_input_is_back():
    import numpy as np

    from pneuservo.sim.result import LazySignals

    signals = LazySignals(3, {"p1": lambda: np.ones(3)})
    signals.add("f1", lambda: signals["p1"] * 2.0)
    del signals["p1"]
    try:
        signals["f1"]
    except KeyError:
        pass
    signals["p1"] = np.full(3, 2.0)
    assert np.array_equal(signals["f1"], np.full(3, 4.0)) and list(signals) == ["f1", "p1"]
