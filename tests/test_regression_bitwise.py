"""The public results of tests/regression_cases.py equal those recorded before the numeric layer was
restructured (tests/data/regression_before_restructure.npz): compiled and VM stepping, batches and
compositions bit for bit; results that pass through an iterative NLP solve or LAPACK (OCP optima,
Melnikov zeros, characteristic roots) to 1e-12 relative, since a different CPU's BLAS kernels may
round differently."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dmech import derive, solvers
from tests.regression_cases import CASES

RECORDED = np.load(Path(__file__).parent / "data" / "regression_before_restructure.npz")
LOOSE = {"cart_pole_ocp", "melnikov", "rfde"}
# Values whose meaning was changed on purpose after the recording, each with the test that checks the
# new meaning independently: the Dirac schemes' 'energy' is now the energy of the state at t_k (it was
# taken at the step midpoint; tests/test_derive_dirac_energy.py).
CHANGED_ON_PURPOSE = {"chaplygin_dirac:sled/inv/energy"}


@pytest.mark.parametrize("case", CASES, ids=[c.__name__ for c in CASES])
def test_results_equal_those_recorded_before_the_restructure(case):
    got = case(derive, solvers)
    keys = {k.split(":", 1)[1] for k in RECORDED if k.startswith(case.__name__ + ":")}
    assert keys and set(got) == keys
    for k, v in got.items():
        if f"{case.__name__}:{k}" in CHANGED_ON_PURPOSE:
            continue
        ref = RECORDED[f"{case.__name__}:{k}"]
        assert v.shape == ref.shape, k
        if case.__name__ in LOOSE:
            np.testing.assert_allclose(v, ref, rtol=1e-12, atol=1e-14, err_msg=k)
        else:
            assert np.array_equal(v, ref, equal_nan=True), (k, np.nanmax(np.abs(v - ref)))
