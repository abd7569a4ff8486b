"""derive.group_map: tau(0) of a map with a removable singularity at 0 is its exact limit (the
Taylor branch at 0), so exp(c xi) written as Rodrigues is accepted for every c (c = 1.5 and 2 were
refused: tau near 0 differs from e by c 1e-20, the absolute tolerance); GroupMap.dtau_inv of a
user map refuses symbols at once instead of running sympy's inverse for minutes."""
import time

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech.derive import ModelError
from dmech.derive._groups import hat3


def _rodrigues(c):
    def tau(x):
        W = hat3(c * x)
        t = sp.sqrt((c * x).dot(c * x))
        return sp.eye(3) + sp.sin(t) / t * W + (1 - sp.cos(t)) / t**2 * W * W
    return tau


@pytest.mark.parametrize("c", [1, 1.5, 2, sp.Rational(3, 2), 5])
def test_scaled_rodrigues_is_accepted(c):
    tau = derive.group_map(derive.SO3(), _rodrigues(c), name="rodrigues")
    exp = derive.expmap(derive.SO3())
    x = [0.3, -0.2, 0.4]
    got = np.array(tau(x).evalf(), dtype=float)
    want = np.array(exp([float(c) * v for v in x]).evalf(), dtype=float)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_a_map_that_misses_the_identity_is_still_refused():
    with pytest.raises(ModelError, match=r"tau\(0\) = .* is not the identity"):
        derive.group_map(derive.SO3(), lambda x: 2 * _rodrigues(2)(x), name="doubled")
    with pytest.raises(ModelError, match=r"tau\(0\) = .* is not the identity"):
        derive.group_map(derive.SO3(), lambda x: _rodrigues(2)(x) + 1e-15 * sp.ones(3, 3), name="offset")


def test_dtau_inv_of_a_user_map_refuses_symbols_at_once():
    tau = derive.group_map(derive.SO3(), _rodrigues(2), name="rodrigues")
    t0 = time.perf_counter()
    with pytest.raises(ModelError, match=r"x holds the symbols \['a', 'b', 'c'\].*pass numbers"):
        tau.dtau_inv(sp.symbols("a b c", real=True))
    assert time.perf_counter() - t0 < 1.0
    # at numbers: the inverse of dtau (dexp^{-1} of 2 xi, times 1/2)
    x = [0.1, 0.2, -0.3]
    got = np.array(tau.dtau_inv(x).evalf(), dtype=float)
    want = np.array(derive.expmap(derive.SO3()).dtau_inv([2 * v for v in x]).evalf(), dtype=float) / 2
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
