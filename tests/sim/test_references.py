"""Reference generators: analytic derivatives, jumps, sequences, arrays, the table."""

import math
import re

import numpy as np
import pytest

from pneuservo.layouts import N_REF, Ref
from pneuservo.params import ParameterError, from_dict
from pneuservo.sim.reference_table import build_reference_table
from pneuservo.sim.references import (
    ArrayRef,
    ConstantRef,
    SawtoothRef,
    SequenceRef,
    SineRef,
    SquareRef,
)


def _central(f, t, h):
    """Central finite differences of the value: first and second derivative."""
    vp, _, _ = f(t + h)
    vm, _, _ = f(t - h)
    v0, _, _ = f(t)
    return (vp - vm) / (2 * h), (vp - 2 * v0 + vm) / (h * h)


@pytest.mark.parametrize(
    "ref",
    [
        SineRef(amplitude=0.019, offset=0.0254, frequency=1.7, phase=0.3),
        SquareRef(amplitude=2.0, offset=1.0, frequency=2.0, phase=-0.4, edge_time=0.05),
        SawtoothRef(amplitude=3.0, offset=-1.0, frequency=1.5, phase=1.1, edge_time=0.08),
        SequenceRef(frequencies=(1.0, 2.5, 4.0), lengths=(1.3, 0.7, 0.9), unit="seconds", phase=0.2),
        SequenceRef(waveform="square", frequencies=(1.0, 3.0), lengths=(2.0,), edge_time=0.02),
    ],
)
def test_analytic_derivatives_match_finite_differences(ref):
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 3.0, 400))
    h = 1e-5
    _, d1, d2 = ref.sample(t)
    fd1, fd2 = _central(ref.sample, t, h)
    # skip points within h of a kink of d1 (sequence boundaries, ends of the ramps)
    _, d1p, _ = ref.sample(t + h)
    _, d1m, _ = ref.sample(t - h)
    smooth = np.abs(d1p - d1m) < 1e3 * h * (np.abs(d2).max() + 1.0)
    assert smooth.sum() > 300
    scale1 = np.abs(d1).max() + 1e-12
    scale2 = np.abs(d2).max() + 1e-12
    assert np.max(np.abs(d1 - fd1)[smooth]) < 1e-5 * scale1
    assert np.max(np.abs(d2 - fd2)[smooth]) < 1e-3 * scale2


def test_sine_values_and_derivatives_known_points():
    ref = SineRef(amplitude=2.0, offset=1.0, frequency=0.5, phase=0.0)
    v, d1, d2 = ref.sample(np.array([0.0, 0.5, 1.0]))
    w = 2 * math.pi * 0.5
    np.testing.assert_allclose(v, [1.0, 3.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d1, [2 * w, 0.0, -2 * w], atol=1e-12)
    np.testing.assert_allclose(d2, [0.0, -2 * w * w, 0.0], atol=1e-12)


def test_ideal_square_levels_and_zero_derivative():
    ref = SquareRef(amplitude=1.0, offset=0.0, frequency=1.0)
    t = np.array([0.0, 0.1, 0.49, 0.5, 0.9, 1.0, -0.1])
    v, d1, d2 = ref.sample(t)
    np.testing.assert_array_equal(v, [1, 1, 1, -1, -1, 1, -1])  # right-continuous, sign(sin)
    assert not d1.any() and not d2.any()


def test_ramped_square_is_continuous_and_centred():
    ref = SquareRef(amplitude=1.0, offset=0.0, frequency=1.0, edge_time=0.04)
    t = np.linspace(-0.1, 1.1, 120001)
    v, d1, _ = ref.sample(t)
    assert np.max(np.abs(np.diff(v))) < 1e-3  # no jump left at 10 µs spacing
    np.testing.assert_allclose(ref.sample(np.array([0.0, 0.5]))[0], [0.0, 0.0], atol=1e-12)
    # outside the ramps it is the ideal square
    ideal = SquareRef(amplitude=1.0, offset=0.0, frequency=1.0).sample(np.array([0.03, 0.3, 0.53, 0.8]))[0]
    np.testing.assert_array_equal(ref.sample(np.array([0.03, 0.3, 0.53, 0.8]))[0], ideal)
    # the integral of d1 across a ramp is the jump height 2 A
    mask = (t > -0.03) & (t < 0.03)
    assert np.trapezoid(d1[mask], t[mask]) == pytest.approx(2.0, rel=1e-6)


def test_sawtooth_shape():
    ref = SawtoothRef(amplitude=1.0, offset=0.0, frequency=2.0)
    v, d1, d2 = ref.sample(np.array([0.0, 0.125, 0.2499, 0.25, 0.375]))
    np.testing.assert_allclose(v, [0.0, 0.5, 0.9996, -1.0, -0.5], atol=1e-12)
    np.testing.assert_allclose(d1, 4.0)  # 2 A f between drops; the drop is not differentiated
    assert not d2.any()


def test_fundamentals_in_phase_with_sine():
    t = np.linspace(0, 1, 20000, endpoint=False)
    for cls, gain in ((SquareRef, 4 / math.pi), (SawtoothRef, 2 / math.pi)):
        v, _, _ = cls(amplitude=1.0, offset=0.0, frequency=1.0, phase=0.7).sample(t)
        b = 2 * np.mean(v * np.sin(2 * math.pi * t + 0.7))
        c = 2 * np.mean(v * np.cos(2 * math.pi * t + 0.7))
        assert b == pytest.approx(gain, rel=1e-3)
        assert abs(c) < 1e-3


def test_sequence_segments_and_phase_continuity():
    ref = SequenceRef(frequencies=(1.0, 2.0, 3.0, 4.0, 5.0, 1.0), lengths=(2.0,), amplitude=1.0, offset=0.0)
    segs = ref.segments()
    assert [s.frequency for s in segs] == [1.0, 2.0, 3.0, 4.0, 5.0, 1.0]
    durations = [2 / f for f in (1, 2, 3, 4, 5, 1)]
    np.testing.assert_allclose([s.duration for s in segs], durations, rtol=1e-12)
    np.testing.assert_allclose([s.periods for s in segs], 2.0, rtol=1e-12)
    assert segs[0].start == 0.0
    for a, b in zip(segs, segs[1:]):
        assert a.end == b.start
    assert ref.duration == pytest.approx(sum(durations))
    # value continuous at each boundary; whole periods: each segment starts at phase 0
    for s in segs[1:]:
        eps = 1e-9
        v, d1, _ = ref.sample(np.array([s.start - eps, s.start, s.start + eps]))
        assert abs(v[0] - v[2]) < 1e-7
        assert abs(v[1]) < 1e-9
        assert d1[1] == pytest.approx(2 * math.pi * s.frequency)  # the new segment's slope
    # inside a segment: the segment's frequency
    mid = segs[2].start + 0.1
    v, _, _ = ref.sample(np.array([mid]))
    assert v[0] == pytest.approx(math.sin(2 * math.pi * 3.0 * 0.1))


def test_sequence_seconds_phase_accumulates():
    ref = SequenceRef(frequencies=(1.0, 2.0), lengths=(0.25, 1.0), unit="seconds", amplitude=1.0, offset=0.0)
    # after 0.25 s at 1 Hz the phase is π/2; the 2 Hz segment continues from there
    v, d1, _ = ref.sample(np.array([0.25, 0.25 + 0.125]))
    np.testing.assert_allclose(v, [1.0, 0.0], atol=1e-12)
    assert d1[1] == pytest.approx(-2 * math.pi * 2.0)


def test_sequence_from_toml_dict():
    ref = from_dict(SequenceRef, {"waveform": "sawtooth", "frequencies": [1, 2], "lengths": [3], "unit": "periods"})
    assert ref.frequencies == (1.0, 2.0) and ref.duration == pytest.approx(4.5)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SineRef(frequency=0.0), "SineRef.frequency"),
        (lambda: SineRef(amplitude=-1.0), "SineRef.amplitude"),
        (lambda: SquareRef(frequency=2.0, edge_time=0.25), "SquareRef.edge_time"),
        (lambda: SawtoothRef(frequency=2.0, edge_time=0.5), "SawtoothRef.edge_time"),
        (lambda: SequenceRef(frequencies=()), "SequenceRef.frequencies"),
        (lambda: SequenceRef(frequencies=(1.0, -2.0)), "SequenceRef.frequencies[1]"),
        (lambda: SequenceRef(frequencies=(1.0, 2.0), lengths=(1.0, 2.0, 3.0)), "SequenceRef.lengths"),
        (lambda: SequenceRef(lengths=(0.0,)), "SequenceRef.lengths[0]"),
        (lambda: ArrayRef(time=[0, 1, 1, 2], value=[0, 1, 2, 3]), "ArrayRef.time[2]"),
        (lambda: ArrayRef(time=[0, 1, 2, 3], value=[0, 1, 2]), "ArrayRef.value"),
        (lambda: ArrayRef(time=[0, 1, 2], value=[0, 1, 2]), "ArrayRef.time"),
        # what scipy's splines raised on (a traceback out of simulate): refused with the field
        (lambda: ArrayRef(time=[0, 0.1, 0.2, 0.3], value=[0, 1, 0, 1], cutoff=1.0), "ArrayRef.time: a smoothing cutoff"),
        (lambda: ArrayRef(time=[0, 1e300, 2e300, 3e300], value=[0, 1, 0, 1]), "ArrayRef.time[1] = 1e+300 s: must lie"),
        (lambda: ArrayRef(time=[0, 1e-300, 2e-300, 3e-300], value=[0, 1, 0, 1]), "ArrayRef.time[1] = 1e-300 s: at least"),
    ],
)
def test_bad_parameters_name_the_field(make, field):
    with pytest.raises(ParameterError, match=re.escape(field)):
        make()


def test_array_ref_interpolates_and_holds_ends():
    t = np.linspace(0, 2, 201)
    ref = ArrayRef(time=t, value=np.sin(3 * t))
    tq = np.linspace(0.3, 1.7, 57)
    v, d1, d2 = ref.sample(tq)
    np.testing.assert_allclose(v, np.sin(3 * tq), atol=1e-6)
    np.testing.assert_allclose(d1, 3 * np.cos(3 * tq), atol=1e-3)
    np.testing.assert_allclose(d2, -9 * np.sin(3 * tq), atol=0.05)
    v, d1, d2 = ref.sample(np.array([-1.0, 5.0]))
    np.testing.assert_allclose(v, [0.0, math.sin(6.0)], atol=1e-12)
    assert not d1.any() and not d2.any()
    with pytest.raises(ValueError):
        ref.time[0] = 1.0  # read-only


def test_array_ref_smoothing_cutoff_filters_noise():
    rng = np.random.default_rng(7)
    t = np.arange(0, 4, 1e-3)
    clean = 0.01 * np.sin(2 * math.pi * t)
    noisy = clean + 1e-4 * rng.standard_normal(t.size)
    raw = ArrayRef(time=t, value=noisy)
    smooth = ArrayRef(time=t, value=noisy, cutoff=5.0)
    tq = t[500:-500]
    true_d1 = 0.02 * math.pi * np.cos(2 * math.pi * tq)
    err_raw = np.sqrt(np.mean((raw.sample(tq)[1] - true_d1) ** 2))
    err_smooth = np.sqrt(np.mean((smooth.sample(tq)[1] - true_d1) ** 2))
    assert err_smooth < 0.05 * err_raw
    assert err_smooth < 0.02 * np.abs(true_d1).max()
    # 1 Hz passes a 5 Hz cutoff nearly unattenuated
    np.testing.assert_allclose(smooth.sample(tq)[0], clean[500:-500], atol=1e-4)


def test_reference_table_layout():
    t = np.linspace(0, 1, 11)
    pos = SineRef(amplitude=0.01, offset=0.02, frequency=1.0)
    tab = build_reference_table("position", t, position=pos)
    v, d1, d2 = pos.sample(t)
    assert tab.shape == (11, N_REF)
    np.testing.assert_array_equal(tab[:, Ref.X_D], v)
    np.testing.assert_array_equal(tab[:, Ref.V_D], d1)
    np.testing.assert_array_equal(tab[:, Ref.A_D], d2)
    assert not tab[:, Ref.F1_D:].any()

    f1, f2 = SineRef(amplitude=67.5, offset=245.0), ConstantRef(value=150.0)
    tab = build_reference_table("force_chamber", t, force1=f1, force2=f2)
    np.testing.assert_array_equal(tab[:, Ref.F1_D], f1.sample(t)[0])
    np.testing.assert_array_equal(tab[:, Ref.DF1_D], f1.sample(t)[1])
    np.testing.assert_array_equal(tab[:, Ref.F2_D], 150.0)
    assert not tab[:, Ref.DF2_D].any() and not tab[:, Ref.X_D].any()

    tab = build_reference_table("force_net", t, net_force=f1)
    np.testing.assert_array_equal(tab[:, Ref.FN_D], f1.sample(t)[0])
    np.testing.assert_array_equal(tab[:, Ref.DFN_D], f1.sample(t)[1])


def test_reference_table_errors():
    t = np.linspace(0, 1, 11)
    with pytest.raises(ParameterError, match="mode = 'speed'"):
        build_reference_table("speed", t, position=SineRef())
    with pytest.raises(ParameterError, match="needs force2="):
        build_reference_table("force_chamber", t, force1=SineRef())
    with pytest.raises(ParameterError, match="position= is not used"):
        build_reference_table("force_net", t, net_force=SineRef(), position=SineRef())
    with pytest.raises(ParameterError, match="t: expected a 1-D"):
        build_reference_table("position", np.zeros((2, 2)), position=SineRef())


def test_array_ref_cutoff_is_the_half_amplitude_frequency():
    # documented response 1 / (1 + (f / cutoff)^4) for evenly spaced samples
    t = np.arange(0, 8, 1e-3)
    for f in (5.0, 10.0, 20.0):
        ref = ArrayRef(time=t, value=np.sin(2 * math.pi * f * t), cutoff=10.0)
        gain = np.ptp(ref.sample(t[2000:-2000])[0]) / 2
        assert gain == pytest.approx(1 / (1 + (f / 10.0) ** 4), rel=5e-3)
