"""The calling convention of dmech's generated libraries, in one place.

Everything the C side and the Python side of a compiled library must agree on is defined here
once: the prototypes of the entry points ``<name>_<entry>`` (as C text for exported headers and as
ctypes types for :func:`bind`), the CasADi calling convention of the generated functions, the
slots of the packed buffer of ``<name>_simulate_packed``, the return and failure codes with their
messages, and the size of the state ``<name>_run_carry`` carries between calls.

The C templates take the same values from ``templates/dmech_abi.h`` (shipped next to every
generated source); ``tests/test_templates.py`` checks that header against :data:`C_DEFINES` and
:data:`ENTRY_POINTS`. :data:`ABI_VERSION` enters the cache key of every library
(``_codegen.build_sources``), so a library built under another convention is never loaded: it is
rebuilt instead of being called through compatibility code. See docs/core_pipeline.md
("Compilation, the driver and tolerances") and docs/embedding_c.md.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass

__all__ = ["ABI_VERSION", "EntryPoint", "ENTRY_POINTS", "ENTRIES", "bind", "prototype", "casadi_prototypes",
           "NAMED_FUNCTIONS", "HEADER", "SLOT_H", "SLOT_TOL", "SLOT_MAX_ITER", "SLOT_CONS_TOL", "SLOT_MODE",
           "SLOT_NONFINITE", "SLOT_ABOVE_TOL", "SLOT_NEWTON", "SLOT_ENERGY", "SLOT_E_MIN", "SLOT_E_MAX", "SLOT_E_JUMP", "MODE_CHECK", "MODE_START", "RUN_OK", "NO_MEMORY", "START_CODES",
           "FAILURES", "NOT_CONVERGED", "SINGULAR", "NONFINITE_JAC", "NONFINITE_RES", "NONFINITE_STATE",
           "EVAL_ERROR", "failure_reason", "failure_kind", "NHIST", "carry_size", "CONSISTENCY_TOL",
           "CASADI_INT", "C_DEFINES"]

#: The generation of this convention. It enters the cache key of every library: raise it whenever
#: a prototype, a slot or a code below changes, and libraries of older generations are rebuilt.
ABI_VERSION = 5

#: ``casadi_int`` of the generated code (``CodeGenerator`` option ``casadi_int``); ctypes reads
#: the work sizes as 8-byte integers.
CASADI_INT = "long long int"

_CTYPES = {"long long": ctypes.c_longlong, "double": ctypes.c_double, "int": ctypes.c_int}


@dataclass(frozen=True)
class EntryPoint:
    """One C entry point ``<name>_<suffix>``.

    Attributes
    ----------
    suffix : str
        The symbol is ``<name>_<suffix>``.
    restype : str
        C type of the result.
    params : tuple of (C type, parameter name)
        Pointer parameters are bound as ``c_void_p`` (numpy buffers are passed by address).
    """

    suffix: str
    restype: str
    params: tuple[tuple[str, str], ...]

    def prototype(self, name: str) -> str:
        """The C declaration for model ``name`` (one line, ending with ``;``)."""
        args = ", ".join(f"{t} {p}" for t, p in self.params)
        return f"{self.restype} {name}_{self.suffix}({args});"

    @property
    def argtypes(self) -> list[type]:
        """ctypes argument types (pointers: ``c_void_p``)."""
        return [ctypes.c_void_p if t.endswith("*") else _CTYPES[t] for t, _ in self.params]

    @property
    def ctypes_restype(self) -> type:
        return _CTYPES[self.restype]


def _params(text: str) -> tuple[tuple[str, str], ...]:
    """``"long long n, const double* x0"`` -> ((``long long``, ``n``), (``const double*``, ``x0``))."""
    out = []
    for item in text.split(","):
        ctype, _, pname = item.strip().rpartition(" ")
        if pname.startswith("*"):
            ctype, pname = ctype + "*", pname[1:]
        out.append((ctype.strip(), pname))
    return tuple(out)


_RUN = ("long long n, const double* x0, const double* zg0, const double* U, const double* P, double h, double tol, "
        "long long max_iter, double* X, double* Z, double* R, double* INV, long long* NIT, double* TOL")

#: Every entry point, in the order dmech_abi.h declares them.
ENTRIES: dict[str, EntryPoint] = {e.suffix: e for e in (
    # the whole run: -1 when every step met tol, -2 out of memory, else the first failed step k
    # (NIT[k] = -code, a code of FAILURES); templates/run_driver.c
    EntryPoint("run", "long long", _params(_RUN)),
    # the same, continuing a run: E (carry_size(NZ) doubles, zero before the first call)
    EntryPoint("run_carry", "long long", _params(_RUN + ", double* E")),
    # run_carry evaluating the invariants only at the steps first, first + every, ...
    EntryPoint("run_every", "long long", _params(
        "long long n, long long every, long long first, " + _RUN.split(", ", 1)[1] + ", double* E")),
    # one run from initial data, with the checks of templates/batch_driver.c: RUN_OK, a START_CODES
    # code, or the first failed step
    EntryPoint("simulate", "long long", _params(
        "long long n, const double* D, const double* x0in, const double* zgin, const double* U, const double* P, "
        "double h, double tol, long long max_iter, double cons_tol, int check, double* X, double* Z, double* R, "
        "double* INV, long long* NIT, double* TOL, double* x0, double* zg, double* cons, long long* INFO")),
    # simulate on one packed buffer B (header slots SLOT_*, then the blocks: see batch_driver.c)
    EntryPoint("simulate_packed", "long long", _params("long long n, double* B, const double* U")),
    # members b0 <= b < b1 of a batch through simulate; returns the number of failed members
    EntryPoint("run_many", "long long", _params(
        "long long b0, long long b1, long long n, const double* D, long long sD, double* x0, double* zg, "
        "const double* U, long long sU, const double* P, long long sP, double h, double tol, long long max_iter, "
        "double cons_tol, long long check, double* X, double* Z, double* R, double* INV, long long* NIT, "
        "double* TOL, double* cons, long long* FAIL, long long* INFO")),
)}

#: entry -> (restype, argtypes), the ctypes view of :data:`ENTRIES`
ENTRY_POINTS: dict[str, tuple[type, list[type]]] = {k: (e.ctypes_restype, e.argtypes) for k, e in ENTRIES.items()}

#: suffixes of every ``<name>_<suffix>`` the driver templates name through ``DMECH_FN(suffix)``: the
#: entry points and the generated functions they call (each gets ``#define DMECH_FN_<suffix>``, so
#: that a model name which is itself a macro is never expanded)
NAMED_FUNCTIONS = (*ENTRIES, "residual", "residual_work", "jacobian", "jacobian_work", "residual_jacobian",
                   "residual_jacobian_work", "invariants", "invariants_work", "init", "init_work")


def bind(cdll: ctypes.CDLL, name: str, entry: str):
    """The ctypes function ``<name>_<entry>`` of ``cdll`` with its argument and result types set."""
    fn = getattr(cdll, f"{name}_{entry}")
    fn.restype, fn.argtypes = ENTRY_POINTS[entry]
    return fn


def prototype(name: str, entry: str) -> str:
    """The C declaration of ``<name>_<entry>``.

    Examples
    --------
    >>> prototype("pendulum", "simulate_packed")
    'long long pendulum_simulate_packed(long long n, double* B, const double* U);'
    """
    return ENTRIES[entry].prototype(name)


def casadi_prototypes(function: str) -> str:
    """The declarations of a generated function ``function`` and its ``function_work`` (CasADi's
    calling convention with ``casadi_real = double``, ``casadi_int = long long int``)."""
    return (f"int {function}(const double** arg, double** res, {CASADI_INT}* iw, double* w, int mem);\n"
            f"int {function}_work({CASADI_INT}* sz_arg, {CASADI_INT}* sz_res, {CASADI_INT}* sz_iw, "
            f"{CASADI_INT}* sz_w);\n")


# -- the packed buffer of <name>_simulate_packed ------------------------------------------------------
#: doubles before the parameters in the buffer of ``<name>_simulate_packed``
HEADER = 12
SLOT_H = 0            # in: the step h
SLOT_TOL = 1          # in: the Newton tolerance
SLOT_MAX_ITER = 2     # in: Newton iterations per step (as a double)
SLOT_CONS_TOL = 3     # in: largest |consistency residual| of accepted initial data
SLOT_MODE = 4         # in: MODE_CHECK | MODE_START bits
SLOT_NONFINITE = 5    # out: 1 when the failed step's residual, unknowns or next state are not finite
SLOT_ABOVE_TOL = 6    # out: how many steps were accepted at a tolerance above tol (round-off)
SLOT_NEWTON = 7       # out: the Newton iterations of all steps of a run that met tol (their sum)
SLOT_ENERGY = 8       # in: the energy's column in the invariants, -1 for none
SLOT_E_MIN = 9        # out: the energy's smallest value over a run that met tol
SLOT_E_MAX = 10       # out: its largest value
SLOT_E_JUMP = 11      # out: its largest change in one step
MODE_CHECK = 1        # check the consistency residuals of the initial data
MODE_START = 2        # start from the x0 and zg in the buffer instead of initial data

# -- return values -------------------------------------------------------------------------------------
RUN_OK = -1           # every step met tol
NO_MEMORY = -2        # the driver could not allocate its work arrays

#: what a negative return value of ``<name>_simulate`` (other than RUN_OK) means
START_CODES = {
    -2: "memory",            # the driver could not allocate its work arrays
    -3: "init_failed",       # the generated init function reported an evaluation error
    -4: "inconsistent",      # the consistency residuals of the initial data are above cons_tol
    -5: "state_nonfinite",   # the initial state computed from the data is not finite
    -6: "data_nonfinite",    # the initial data are not finite
}

# failure codes, written as NIT[k] = -code at the failed step k
NOT_CONVERGED = 1
SINGULAR = 2
NONFINITE_JAC = 3
NONFINITE_RES = 4
NONFINITE_STATE = 5
EVAL_ERROR = 6

#: What the driver's failure codes (``NIT[k] = -code`` at the failed step k) mean.
FAILURES = {
    NOT_CONVERGED: "did not converge within max_iter Newton iterations",
    SINGULAR: "the Newton system is singular (a zero or negligible pivot of the Newton matrix: e.g. "
              "dependent or degenerate constraints, a singular mass matrix)",
    NONFINITE_JAC: "the Newton matrix is not finite",
    NONFINITE_RES: "the residual is not finite",
    NONFINITE_STATE: "the next state or the invariants are not finite (the dynamics overflowed)",
    EVAL_ERROR: "a generated function reported an evaluation error",
}


def failure_reason(code: int) -> str:
    """The text for a driver failure code (``-NIT[k]`` of the failed step).

    Examples
    --------
    >>> failure_reason(4)
    'the residual is not finite'
    """
    return FAILURES.get(int(code), f"failed with unknown code {code}")


def failure_kind(nit: int) -> str:
    """What a failed step's ``NIT`` entry says: ``NIT = -code`` ("tol" for code 1, "singular" for 2,
    else "code<n>"); a non-negative entry (no code) is a tolerance failure."""
    code = -nit if nit < 0 else NOT_CONVERGED
    return {NOT_CONVERGED: "tol", SINGULAR: "singular"}.get(code, f"code{code}")


# -- sizes ---------------------------------------------------------------------------------------------
#: How many of the predictor's past errors the driver keeps.
NHIST = 4


def carry_size(nz: int) -> int:
    """Doubles of the state ``<name>_run_carry`` hands from call to call (``DMECH_CARRY`` in
    templates/run_driver.c): the backward differences of the predictor's last NHIST errors, their
    count, the degree of their extrapolation, two flags (factors present, last first guess within
    tol), the round-off floor, the row weights, the pivots and the LU factors of the Newton matrix.

    Examples
    --------
    >>> carry_size(2)
    21
    """
    return nz * nz + (NHIST + 2) * nz + 5


#: Largest |consistency residual| of accepted initial data (constraints at the initial data): the
#: test of ``Simulator.run`` and of the exported ``main.c``.
CONSISTENCY_TOL = 1e-9

#: Every integer ``#define`` of templates/dmech_abi.h and its value (the test compares them).
C_DEFINES: dict[str, int] = {
    "DMECH_ABI_VERSION": ABI_VERSION,
    "DMECH_RUN_OK": RUN_OK, "DMECH_NO_MEMORY": NO_MEMORY,
    **{f"DMECH_{v.upper()}": k for k, v in START_CODES.items() if k != NO_MEMORY},
    "DMECH_NOT_CONVERGED": NOT_CONVERGED, "DMECH_SINGULAR": SINGULAR, "DMECH_NONFINITE_JAC": NONFINITE_JAC,
    "DMECH_NONFINITE_RES": NONFINITE_RES, "DMECH_NONFINITE_STATE": NONFINITE_STATE, "DMECH_EVAL_ERROR": EVAL_ERROR,
    "DMECH_NHIST": NHIST,
    "DMECH_HDR": HEADER, "DMECH_SLOT_H": SLOT_H, "DMECH_SLOT_TOL": SLOT_TOL, "DMECH_SLOT_MAX_ITER": SLOT_MAX_ITER,
    "DMECH_SLOT_CONS_TOL": SLOT_CONS_TOL, "DMECH_SLOT_MODE": SLOT_MODE, "DMECH_SLOT_NONFINITE": SLOT_NONFINITE,
    "DMECH_SLOT_ABOVE_TOL": SLOT_ABOVE_TOL, "DMECH_SLOT_NEWTON": SLOT_NEWTON, "DMECH_SLOT_ENERGY": SLOT_ENERGY,
    "DMECH_SLOT_E_MIN": SLOT_E_MIN, "DMECH_SLOT_E_MAX": SLOT_E_MAX, "DMECH_SLOT_E_JUMP": SLOT_E_JUMP,
    "DMECH_MODE_CHECK": MODE_CHECK, "DMECH_MODE_START": MODE_START,
}
