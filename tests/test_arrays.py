import numpy as np
import pytest

from casmocap._arrays import median, quantile


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 10, 64])
def test_median_equals_numpys(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = rng.normal(size=n) * rng.integers(1, 1000)
        assert median(x) == pytest.approx(float(np.median(x)), rel=0, abs=0)


def test_median_of_nan_or_nothing_is_nan():
    assert np.isnan(median([1.0, np.nan, 2.0]))
    assert np.isnan(median([]))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 47])
def test_quantile_equals_numpys_linear_quantile(n):
    x = np.random.default_rng(n).normal(size=n)
    for q in (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0):
        assert quantile(x, q) == pytest.approx(float(np.quantile(x, q)), rel=1e-15, abs=1e-15)
    assert np.isnan(quantile([0.0, np.nan], 0.5))
