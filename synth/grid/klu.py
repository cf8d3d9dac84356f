"""KLU, SuiteSparse's sparse LU for circuit matrices, through its C interface.

kvxopt ships KLU as a shared library and wraps its analysis, factorisation and solves, but not
`klu_refactor`: a numeric factorisation that keeps the pivot sequence of an earlier one on the
same pattern and so skips the pivot search and the symbolic work of the left-looking kernel. On
the PEGASE 2869 power-flow Jacobian (5.2k x 5.2k, 36.6k entries) a factorisation with pivoting
takes about 5.2 ms and a refactorisation about 1.7 ms (docs/powerflow.md, section 3). This module
binds the eight functions it needs, from the library kvxopt installed, with ctypes:

    klu_defaults, klu_analyze, klu_free_symbolic     the pattern's analysis (BTF + AMD order)
    klu_factor, klu_refactor, klu_free_numeric       L U = P A Q on that order
    klu_solve, klu_tsolve                            A x = b and A^T x = b through L U

A Newton run factorises one Jacobian per step, all on one pattern, and drops the previous LU as
it makes the next. So the storage of an LU that nothing refers to any more is kept with the
pattern (`Symbolic`), and the next factorisation of that pattern is a refactorisation into it,
on its pivot sequence. Only LUs that no one can use again are recycled: no caller has to say
which factor it is done with.

A refactorisation uses pivots chosen for other values, so it is only as good as those pivots are
for the new ones. `Numeric` therefore checks the first solve after a refactorisation (its
normwise backward error) and factorises afresh with pivoting when it exceeds
`REFACTOR_BACKWARD_ERROR`: every solve it returns is one of a stable LU.

Every call gets its own `klu_common` (the struct holds the call's status), and ctypes releases
the GIL while KLU runs; the one step that changes an LU after it was made (the check's
refactorisation with pivoting) holds the LU's lock, so solves from several threads are safe.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import threading

import numpy as np
import scipy.sparse as sp

import kvxopt


class KluCommon(ctypes.Structure):
    """`klu_common` of KLU 1.3 (klu.h): the options and the status of one call."""
    _fields_ = [
        ("tol", ctypes.c_double), ("memgrow", ctypes.c_double), ("initmem_amd", ctypes.c_double),
        ("initmem", ctypes.c_double), ("maxwork", ctypes.c_double),
        ("btf", ctypes.c_int), ("ordering", ctypes.c_int), ("scale", ctypes.c_int),
        ("user_order", ctypes.c_void_p), ("user_data", ctypes.c_void_p),
        ("halt_if_singular", ctypes.c_int), ("status", ctypes.c_int), ("nrealloc", ctypes.c_int),
        ("structural_rank", ctypes.c_int), ("numerical_rank", ctypes.c_int),
        ("singular_col", ctypes.c_int), ("noffdiag", ctypes.c_int),
        ("flops", ctypes.c_double), ("rcond", ctypes.c_double), ("condest", ctypes.c_double),
        ("rgrowth", ctypes.c_double), ("work", ctypes.c_double),
        ("memusage", ctypes.c_size_t), ("mempeak", ctypes.c_size_t),
    ]


KLU_OK = 0

# The largest normwise backward error of the first solve through a refactorised LU (`Numeric`);
# a stable LU of a double matrix gives about 1e-16 here, a refactorisation whose reused pivots
# have become small relative to their columns gives orders of magnitude more.
REFACTOR_BACKWARD_ERROR = 1e-12


def _library_path() -> str:
    """kvxopt's bundled libklu (auditwheel puts it in kvxopt.libs, delocate in kvxopt/.dylibs),
    else the system's (a kvxopt built against it)."""
    package = os.path.dirname(kvxopt.__file__)
    for pattern in (os.path.join(package, os.pardir, "kvxopt.libs", "libklu*.so*"),
                    os.path.join(package, ".dylibs", "libklu*.dylib")):
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    system = ctypes.util.find_library("klu")
    if system:
        return system
    raise ImportError(f"KLU's shared library was found neither beside kvxopt ({package}) nor on "
                      "the system; synth.grid.klu needs the kvxopt wheel, which bundles SuiteSparse")


def _bind(library: ctypes.CDLL) -> ctypes.CDLL:
    pointer, integer, common = ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(KluCommon)
    signatures = {
        "klu_defaults": (integer, [common]),
        "klu_analyze": (pointer, [integer, pointer, pointer, common]),
        "klu_factor": (pointer, [pointer, pointer, pointer, pointer, common]),
        "klu_refactor": (integer, [pointer, pointer, pointer, pointer, pointer, common]),
        "klu_solve": (integer, [pointer, pointer, integer, integer, pointer, common]),
        "klu_tsolve": (integer, [pointer, pointer, integer, integer, pointer, common]),
        "klu_free_symbolic": (integer, [ctypes.POINTER(pointer), common]),
        "klu_free_numeric": (integer, [ctypes.POINTER(pointer), common]),
    }
    for name, (result, arguments) in signatures.items():
        function = getattr(library, name)
        function.restype, function.argtypes = result, arguments
    return library


_KLU = _bind(ctypes.CDLL(_library_path()))


def _common() -> KluCommon:
    common = KluCommon()
    _KLU.klu_defaults(ctypes.byref(common))
    return common


def _check_layout() -> None:
    # klu_defaults' documented values land in the fields this struct declares only when its
    # layout is the library's: a guard against a kvxopt built with another KLU
    common = _common()
    if not (common.tol == 0.001 and common.memgrow == 1.2 and common.initmem == 10.0
            and common.btf == 1 and common.ordering == 0 and common.scale == 2
            and common.halt_if_singular == 1 and common.status == KLU_OK):
        raise ImportError("the KLU library bundled with kvxopt has an unexpected klu_common layout")


_check_layout()


# How many given-up LUs a pattern keeps for refactorisation (`Symbolic.factor`); each holds
# L and U, about 2 MB on the PEGASE 2869 Jacobian.
SPARE_LUS = 4


def _free_numeric(handle: int) -> None:
    _KLU.klu_free_numeric(ctypes.byref(ctypes.c_void_p(handle)), ctypes.byref(_common()))


class Symbolic:
    """KLU's analysis of one square CSC pattern: the BTF form and the AMD order of its blocks.

    It also keeps the storage of up to SPARE_LUS LUs of this pattern that nothing refers to
    any more (`Numeric` gives its LU back when it is collected): `factor` refactorises one of
    them on its pivot sequence before it factorises with a pivot search.
    """

    def __init__(self, n: int, indptr: np.ndarray, indices: np.ndarray):
        self.n = int(n)
        self.indptr = np.ascontiguousarray(indptr, dtype=np.int32)
        self.indices = np.ascontiguousarray(indices, dtype=np.int32)
        if self.indptr.shape != (self.n + 1,) or self.indices.shape != (int(self.indptr[-1]),):
            raise ValueError("indptr and indices are not a CSC pattern of an n x n matrix")
        # the most entries in a row or a column: times max |a_ij|, a bound on |A|_1 and |A|_inf
        self.line_entries = int(max(np.max(np.diff(self.indptr), initial=0),
                                    np.max(np.bincount(self.indices, minlength=1), initial=0)))
        self._spare: list[int] = []
        # one scipy matrix of the pattern whose values each check points at (building a new
        # one per check, with scipy's format checks, costs as much as the product)
        self._product = sp.csc_matrix((np.zeros(self.indices.size), self.indices, self.indptr),
                                      shape=(self.n, self.n))
        self._product_lock = threading.Lock()
        common = _common()
        self._handle = _KLU.klu_analyze(self.n, self.indptr.ctypes.data, self.indices.ctypes.data,
                                        ctypes.byref(common))
        if not self._handle:
            raise RuntimeError(f"klu_analyze failed (status {common.status})")

    def factor(self, values: np.ndarray, recycle: bool = True) -> "Numeric":
        """An LU of the matrix with this pattern and these CSC values.

        A spare LU of this pattern is refactorised on its pivot sequence (`klu_refactor`), and
        its first solve checked (`Numeric`); without one (or `recycle` False), or when that
        meets a zero pivot, the matrix is factorised with partial pivoting (`klu_factor`).

        Raises RuntimeError "Factor is exactly singular" when a pivot is zero."""
        values = self._as_values(values)
        try:
            handle = self._spare.pop() if recycle else None
        except IndexError:               # none spare (list.pop is atomic across threads)
            handle = None
        if handle is None:
            return Numeric(self, self._pivoted(values), values)
        common = _common()
        done = _KLU.klu_refactor(self.indptr.ctypes.data, self.indices.ctypes.data,
                                 values.ctypes.data, self._handle, handle, ctypes.byref(common))
        if done and common.status == KLU_OK:
            return Numeric(self, handle, values, checked=False)
        _free_numeric(handle)
        return Numeric(self, self._pivoted(values), values)

    def _pivoted(self, values: np.ndarray) -> int:
        common = _common()
        handle = _KLU.klu_factor(self.indptr.ctypes.data, self.indices.ctypes.data,
                                 values.ctypes.data, self._handle, ctypes.byref(common))
        if not handle or common.status != KLU_OK:
            if handle:
                _free_numeric(handle)
            raise RuntimeError(f"Factor is exactly singular (KLU status {common.status})")
        return handle

    def __reduce__(self):
        raise TypeError("a KLU analysis lives in this process's memory and cannot be pickled")

    def _give_back(self, handle: int) -> None:
        if len(self._spare) < SPARE_LUS:
            self._spare.append(handle)
        else:
            _free_numeric(handle)

    def _as_values(self, values: np.ndarray) -> np.ndarray:
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.shape != self.indices.shape:
            raise ValueError(f"{values.size} values for a pattern of {self.indices.size} entries")
        return values

    def __del__(self):
        for handle in getattr(self, "_spare", ()):
            _free_numeric(handle)
        handle = getattr(self, "_handle", None)
        if handle:
            _KLU.klu_free_symbolic(ctypes.byref(ctypes.c_void_p(handle)), ctypes.byref(_common()))
            self._handle = None


class Numeric:
    """One LU of a matrix on a `Symbolic` pattern, and the solves through it.

    An LU made by refactorisation (on the pivot sequence of an earlier matrix) is checked at
    its first solve: the normwise backward error |A x - b|_inf / (a |x|_inf + |b|_inf) must not
    exceed REFACTOR_BACKWARD_ERROR (a stable LU of a double matrix gives about 1e-16), else the
    matrix is factorised afresh with pivoting, in place, and that solve is repeated. A solve
    from this object is therefore always one of a stable LU, at the cost of one sparse product
    per refactorisation. Here a = max |a_ij| times the most entries in a row or column, an
    upper bound on |A|_inf that costs one pass over the values; it overstates |A|_inf by at
    most that count (about ten on a power-flow Jacobian), far less than the gap between the
    errors the threshold separates.

    When the object is collected its LU's storage goes back to the pattern (`Symbolic`).
    """

    def __init__(self, symbolic: Symbolic, handle: int, values: np.ndarray, checked: bool = True):
        self.symbolic = symbolic
        self._handle = handle
        self._values = values            # the matrix it factorises
        self._checked = checked          # False: refactorised, its first solve not yet checked
        self._lock = threading.Lock()    # held while the first solve is checked

    def __reduce__(self):
        raise TypeError("a KLU factorisation lives in this process's memory and cannot be pickled")

    @property
    def values(self) -> np.ndarray:
        """The CSC values of the matrix this is the LU of."""
        return self._values

    def _factor_afresh(self) -> None:
        handle = self.symbolic._pivoted(self._values)      # RuntimeError when singular
        _free_numeric(self._handle)
        self._handle, self._checked = handle, True

    def _backward_error(self, rhs: np.ndarray, x: np.ndarray, transposed: bool) -> float:
        symbolic = self.symbolic
        with symbolic._product_lock:
            a = symbolic._product
            a.data = self._values
            residual = rhs - (a.T @ x if transposed else a @ x)
        norm_bound = float(np.max(np.abs(self._values))) * symbolic.line_entries
        scale = norm_bound * float(np.max(np.abs(x))) + float(np.max(np.abs(rhs)))
        error = float(np.max(np.abs(residual))) / scale if scale > 0 else 0.0
        return error if np.isfinite(error) else np.inf

    def solve(self, rhs: np.ndarray, transposed: bool = False) -> np.ndarray:
        """A^-1 rhs (or A^-T rhs), rhs a vector or an (n, k) array of columns."""
        n = self.symbolic.n
        rhs = np.asarray(rhs, dtype=np.float64)
        if rhs.shape[0] != n:
            raise ValueError(f"right-hand side of {rhs.shape[0]} rows for an {n} x {n} LU")
        if not self._checked:
            with self._lock:
                if not self._checked:    # (another thread may have checked it meanwhile)
                    solution = self._klu_solve(rhs, transposed)
                    if solution.size:
                        if self._backward_error(rhs, solution, transposed) > REFACTOR_BACKWARD_ERROR:
                            self._factor_afresh()
                            solution = self._klu_solve(rhs, transposed)
                        self._checked = True
                    return solution
        return self._klu_solve(rhs, transposed)

    def _klu_solve(self, rhs: np.ndarray, transposed: bool) -> np.ndarray:
        n = self.symbolic.n
        nrhs = 1 if rhs.ndim == 1 else rhs.shape[1]
        work = np.array(rhs, dtype=np.float64, order="F", copy=True)
        if nrhs == 0 or n == 0:
            return work
        common = _common()
        solver = _KLU.klu_tsolve if transposed else _KLU.klu_solve
        if not solver(self.symbolic._handle, self._handle, n, nrhs, work.ctypes.data,
                      ctypes.byref(common)):
            raise RuntimeError(f"klu_solve failed (status {common.status})")
        return work

    def __del__(self):
        handle = getattr(self, "_handle", None)
        if handle:
            self._handle = None
            self.symbolic._give_back(handle)
