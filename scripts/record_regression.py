"""Record tests/data/regression_before_restructure.npz from tests/regression_cases.py (run once,
before the numeric layer was restructured; re-running it after would defeat its purpose)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.regression_cases import CASES  # noqa: E402

try:
    from dmech import derive, solvers  # noqa: E402
except ImportError:
    from dmech import derive  # noqa: E402
    from dmech import solvers  # noqa: E402

out = {}
for case in CASES:
    out |= {f"{case.__name__}:{k}": v for k, v in case(derive, solvers).items()}
np.savez(ROOT / "tests" / "data" / "regression_before_restructure.npz", **out)
print(len(out), "arrays")
