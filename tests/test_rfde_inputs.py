"""Arguments and caches of the delay-equation solvers (docs/delay_equations.md): steps and final times
through the shared validators, caches keyed by content (never by id)."""
from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import sympy as sp

from dmech import derive, solvers
from dmech.derive import ModelError
from dmech.derive.models import hayes, negative_feedback

a = sp.Symbol("a", real=True)


@pytest.mark.parametrize("T", [math.inf, np.inf, -math.inf, math.nan])
def test_an_infinite_final_time_is_a_clear_error(T):
    """T = inf raised a raw OverflowError (ceil(inf)) from solve_rfde."""
    ex = negative_feedback()
    with pytest.raises(ModelError, match="T must be a positive finite number"):
        solvers.solve_rfde(ex.model, ex.history, T, 0.125, ex.params)
    with pytest.raises(ModelError, match="T must be a positive finite number"):
        solvers.solve_rfde_general(ex.model, ex.history, T, 0.125, ex.params)
    with pytest.raises(ModelError, match="T must be a positive finite number"):
        solvers.fundamental_matrix(ex.model, T, 0.125, ex.params)


def test_step_and_final_time_problems_are_listed_together():
    ex = negative_feedback()
    with pytest.raises(ModelError, match=r"(?s)h must be a positive finite number.*T must be a positive finite"):
        solvers.solve_rfde(ex.model, ex.history, -1.0, math.inf, ex.params)
    sol = solvers.solve_rfde(ex.model, ex.history, sp.Rational(3, 2), 0.125, ex.params)   # exact T still accepted
    assert sol.T == 1.5


def test_equal_models_share_one_compiled_solver():
    """Keyed by content: a second, equal model object reuses the compiled solver (it was keyed by id(model):
    a rebuild per object, and an id reused after garbage collection could return another model's solver)."""
    one, two = negative_feedback().model, negative_feedback().model
    assert one is not two and one.content_key == two.content_key
    assert solvers.compile_rfde(one) is solvers.compile_rfde(two)
    other = derive.LinearRFDE(A0=[[0]], delays=[(1, [[-a]])], params=[a], name="neg_feedback_other")
    assert solvers.compile_rfde(other) is not solvers.compile_rfde(one)
    b = sp.Symbol("a")   # the same name without the real assumption: another model
    assert derive.LinearRFDE(A0=[[0]], delays=[(1, [[-b]])], params=[b], name="neg_feedback").content_key \
        != one.content_key


def test_histories_with_equal_content_share_a_prepared_solve():
    ex = hayes()
    x1 = solvers.solve_rfde(ex.model, ex.history, 2, 1 / 8, ex.params).x
    x2 = solvers.solve_rfde(ex.model, hayes().history, 2, 1 / 8, ex.params).x
    assert np.array_equal(x1, x2)
    assert ex.history.content_key == hayes().history.content_key


def test_a_bool_parameter_is_refused_even_after_an_equal_number_was_cached():
    """The prepared-solve memo keyed (name, value): True == 1, so a bool reached the cached entry of 1."""
    ex = negative_feedback()
    solvers.solve_rfde(ex.model, ex.history, 1, 0.25, {a: 1})
    with pytest.raises((TypeError, ValueError), match="bool|True"):
        solvers.solve_rfde(ex.model, ex.history, 1, 0.25, {a: True})
    solvers.solve_rfde_general(ex.model, ex.history, 1, 0.25, {a: 1})
    with pytest.raises((TypeError, ValueError), match="bool|True"):
        solvers.solve_rfde_general(ex.model, ex.history, 1, 0.25, {a: True})


@pytest.mark.parametrize("bad", [3.0, True, 0, "3"])
def test_stage_and_count_arguments_are_positive_integers(bad):
    ex = negative_feedback()
    with pytest.raises((ValueError, TypeError)):
        solvers.compile_rfde(ex.model, stages=bad)
    with pytest.raises((ValueError, TypeError)):
        solvers.characteristic_roots(ex.model, ex.params, count=bad)
    with pytest.raises((ValueError, TypeError)):
        solvers.characteristic_roots(ex.model, ex.params, N=bad)
    with pytest.raises(ValueError, match="partitions must be a positive integer"):
        solvers.voc_mp(ex.model, ex.history, 1.0, 0.25, 0, ex.params)


def test_pickled_models_keep_their_content_key():
    m = hayes().model
    assert pickle.loads(pickle.dumps(m)).content_key == m.content_key
