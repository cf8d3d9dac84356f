"""KLU through its C interface (synth.grid.klu): solves against scipy's, the recycled LU's
refactorisation, and the check that turns a refactorisation on bad pivots into a pivoted one."""
import pickle

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from synth.grid import klu


def _csc(matrix) -> sp.csc_matrix:
    a = sp.csc_matrix(matrix)
    a.sort_indices()
    return a


def _random_matrix(seed: int, n: int = 60) -> sp.csc_matrix:
    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=0.08, random_state=rng) + sp.diags(rng.uniform(1.0, 2.0, n))
    return _csc(a)


def _backward_error(a, x, b) -> float:
    return float(np.max(np.abs(a @ x - b)) / (abs(a).sum(axis=1).max() * np.max(np.abs(x))
                                              + np.max(np.abs(b))))


def test_solves_match_scipy_for_vectors_blocks_and_transposes():
    a = _random_matrix(0)
    symbolic = klu.Symbolic(a.shape[0], a.indptr, a.indices)
    lu = symbolic.factor(a.data)
    rng = np.random.default_rng(1)
    b = rng.standard_normal(a.shape[0])
    block = rng.standard_normal((a.shape[0], 3))
    np.testing.assert_allclose(lu.solve(b), spla.spsolve(a, b), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lu.solve(b, transposed=True), spla.spsolve(a.T.tocsc(), b),
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lu.solve(block), spla.spsolve(a, block), rtol=1e-10, atol=1e-12)
    assert lu.solve(np.zeros((a.shape[0], 0))).shape == (a.shape[0], 0)


def test_a_dropped_lu_is_refactorised_for_the_next_matrix_of_its_pattern():
    a = _random_matrix(2)
    symbolic = klu.Symbolic(a.shape[0], a.indptr, a.indices)
    lu = symbolic.factor(a.data)
    handle = lu._handle
    del lu                                   # nothing refers to it: its storage is kept
    assert symbolic._spare == [handle]
    values = a.data * np.random.default_rng(3).uniform(0.5, 1.5, a.data.size)
    second = symbolic.factor(values)
    assert second._handle == handle and symbolic._spare == []
    assert not second._checked               # a refactorisation, checked at its first solve
    b = np.arange(1.0, a.shape[0] + 1.0)
    changed = sp.csc_matrix((values, a.indices, a.indptr), shape=a.shape)
    np.testing.assert_allclose(second.solve(b), spla.spsolve(changed, b), rtol=1e-10, atol=1e-12)
    assert second._checked


def test_a_refactorisation_on_pivots_gone_bad_is_redone_with_pivoting():
    # dense 2x2: the first matrix pivots on its diagonal; on the second that pivot is 1e-14
    pattern = _csc(np.ones((2, 2)))
    symbolic = klu.Symbolic(2, pattern.indptr, pattern.indices)
    first = _csc(np.array([[1.0, 0.5], [0.5, 1.0]]))
    lu = symbolic.factor(first.data)
    del lu
    bad = np.array([[1e-14, 1.0], [1.0, 1.0]])
    lu = symbolic.factor(_csc(bad).data)
    assert not lu._checked
    b = np.array([1.0, 2.0])
    unchecked = lu._klu_solve(b, transposed=False)
    assert _backward_error(bad, unchecked, b) > klu.REFACTOR_BACKWARD_ERROR   # bad pivots
    x = lu.solve(b)
    assert lu._checked
    assert _backward_error(bad, x, b) < 1e-15
    np.testing.assert_allclose(x, np.linalg.solve(bad, b), rtol=1e-12)


def test_a_zero_pivot_on_the_kept_sequence_falls_back_to_pivoting():
    pattern = _csc(np.ones((2, 2)))
    symbolic = klu.Symbolic(2, pattern.indptr, pattern.indices)
    lu = symbolic.factor(_csc(np.array([[2.0, 1.0], [1.0, 2.0]])).data)
    del lu
    zero_pivot = np.array([[0.0, 1.0], [1.0, 1.0]])
    values = np.array([0.0, 1.0, 1.0, 1.0])        # CSC of zero_pivot, the zero kept explicit
    lu = symbolic.factor(values)
    b = np.array([3.0, 5.0])
    np.testing.assert_allclose(lu.solve(b), np.linalg.solve(zero_pivot, b), rtol=1e-12)


def test_singular_matrix_and_wrong_shapes_are_refused():
    pattern = _csc(np.ones((2, 2)))
    symbolic = klu.Symbolic(2, pattern.indptr, pattern.indices)
    with pytest.raises(RuntimeError, match="singular"):
        symbolic.factor(np.array([1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="values"):
        symbolic.factor(np.ones(3))
    lu = symbolic.factor(np.array([2.0, 1.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="rows"):
        lu.solve(np.ones(3))
    with pytest.raises(ValueError, match="CSC pattern"):
        klu.Symbolic(3, pattern.indptr, pattern.indices)
    with pytest.raises(TypeError, match="pickled"):          # a raw pointer in another process
        pickle.dumps(lu)


def test_threads_solving_through_one_unchecked_refactorisation_all_get_the_stable_solve():
    # the check's refactorisation with pivoting changes the LU: it runs once, under the LU's
    # lock, and every thread's solve is one of the stable LU
    import concurrent.futures

    pattern = _csc(np.ones((2, 2)))
    bad = np.array([[1e-14, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 2.0])
    expected = np.linalg.solve(bad, b)
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        for _ in range(50):
            symbolic = klu.Symbolic(2, pattern.indptr, pattern.indices)   # no spare LU yet
            lu = symbolic.factor(_csc(np.array([[1.0, 0.5], [0.5, 1.0]])).data)
            del lu                                   # its pivots are kept for the next one
            lu = symbolic.factor(_csc(bad).data)
            assert not lu._checked                   # refactorised on the diagonal pivot 1e-14
            solutions = list(pool.map(lambda _: lu.solve(b), range(8)))
            for x in solutions:
                np.testing.assert_allclose(x, expected, rtol=1e-12)
