import numpy as np
import pytest
from conftest import Static

from insim.base import earth
from insim.simulation import gnss


def test_epochs_rate_offset_and_outages():
    spec = gnss.GnssSpec(rate_hz=2.0, outages=[(10.0, 20.0)], offset_s=0.25)
    t = gnss.epochs(spec, 0.0, 60.0)
    assert t[0] == pytest.approx(0.75)
    assert np.allclose(np.diff(t)[t[:-1] < 9], 0.5)
    assert not np.any((t >= 10) & (t < 20))
    assert len(gnss.epochs(gnss.GnssSpec(rate_hz=0.0), 0, 60)) == 0


def test_lever_arm_and_noise_statistics(rng):
    tr = Static(2000.0, rph=(0.0, 0.0, np.pi / 2))
    spec = gnss.GnssSpec(rate_hz=1.0, sd_ned=(0.02, 0.03, 0.05), lever_arm_b=(1.0, 0.0, -2.0))
    meas = gnss.simulate(tr, spec, rng)
    err = earth.lla_difference_ned(meas.lla, tr.lla)
    # heading east: body forward is east; antenna 2 m above
    np.testing.assert_allclose(err.mean(0), [0.0, 1.0, -2.0], atol=0.01)
    # sample sd within 8 % (2000 epochs: four sigma of the sd estimate is ~6 %)
    np.testing.assert_allclose(err.std(0), [0.02, 0.03, 0.05], rtol=0.08)


def test_correlated_error_has_its_sd(rng):
    tr = Static(20000.0)
    spec = gnss.GnssSpec(rate_hz=1.0, sd_ned=(1e-6,) * 3, gm_sd_ned=(0.1, 0.1, 0.2),
                         gm_tau_s=30.0, lever_arm_b=(0, 0, 0))
    err = earth.lla_difference_ned(gnss.simulate(tr, spec, rng).lla, tr.lla)
    # 20000 s / 30 s ~ 670 correlation times: sd within 12 %
    np.testing.assert_allclose(err.std(0), [0.1, 0.1, 0.2], rtol=0.12)
    r1 = np.corrcoef(err[:-30, 0], err[30:, 0])[0, 1]
    assert r1 == pytest.approx(np.exp(-1), abs=0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(rate_hz=50.0), r"^`rate_hz` must be 0 \(no GNSS\) or within \[0.1, 20\] Hz, got 50.0$"),
     (dict(rate_hz=np.nan), r"^`rate_hz` must be 0"),
     (dict(sd_ned=(0.1, 0.1)), r"^`sd_ned` must be three numbers"),
     (dict(sd_ned=(0.1, 0.0, 0.1)), r"^`sd_ned\[1\]` must be finite and positive, got 0.0$"),
     (dict(sd_ned=(0.1, 0.1, np.inf)), r"^`sd_ned\[2\]` must be finite and positive, got inf$"),
     (dict(gm_sd_ned=(0.0, -1.0, 0.0)), r"^`gm_sd_ned\[1\]` must be finite and non-negative"),
     (dict(gm_tau_s=0.0), r"^`gm_tau_s` must be finite and positive, got 0.0$"),
     (dict(lever_arm_b=(1.0,)), r"^`lever_arm_b` must be three finite numbers"),
     (dict(lever_arm_b=(1.0, 0.0, np.nan)), r"^`lever_arm_b` must be three finite numbers"),
     (dict(outages=[(10.0, 5.0)]), r"^`outages\[0\]` must be \[start_s, end_s\], finite, with 0 <= start_s"),
     (dict(outages=[(0.0, 1.0), (5.0, np.inf)]), r"^`outages\[1\]` must be"),
     (dict(outages=5), r"^`outages` must be a list"),
     (dict(offset_s=np.nan), r"^`offset_s` must be finite and non-negative, got nan$")],
)
def test_bad_spec(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gnss.GnssSpec(**kwargs)


def test_spec_stores_float_tuples():
    spec = gnss.GnssSpec(sd_ned=[1, 2, 3], lever_arm_b=np.array([0, 0, -1]), outages=[[1, 2]])
    assert spec.sd_ned == (1.0, 2.0, 3.0) and spec.lever_arm_b == (0.0, 0.0, -1.0)
    assert spec.outages == [(1.0, 2.0)]
