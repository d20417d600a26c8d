"""The corner system Ψ of Eq. 4.17 over the AEMS-SR graph: the path weights from the root to every corner.

:func:`prepare_corner_psi` finds the expanded corners reachable under π̂. Small systems are solved
with NumPy (:func:`corner_system` builds the system, the planner solves it and hands Ψ back with
:func:`set_corner_psi`), larger ones from an inverse kept up to date across the search
(:func:`solve_corner_psi`). numba's cache does not follow calls across files: the planner
discards these kernels' cache when any kernel module changed
(:func:`~torchrl_statebelief.pomdp.numba_cache.discard_stale_caches`).
"""

from __future__ import annotations

import numba
import numpy as np

from torchrl_statebelief.planning._graph import ROOT, Graph, next_stamp

__all__ = ["corner_system", "prepare_corner_psi", "set_corner_psi", "solve_corner_psi"]


# -------------------------------------------------------------- solution
@numba.njit(cache=True)
def prepare_corner_psi(g: Graph) -> bool:
    """Finds the expanded corners reachable under π̂ if Ψ is out of date; whether the system needs a solve.

    The corners are met in a depth-first walk of the origins' flows, in the flows' order. With
    none, the unexpanded corners' Ψ is the root's flow itself and the solution is complete.
    """
    if g.solved:
        return False
    for corner in g.order:
        g.position[g.corner_state[corner]] = -1
    root_start, root_count = g.flow_start[ROOT], g.flow_size[ROOT]
    stamp = next_stamp(g)
    frontier = np.empty(g.num_states, np.int64)
    top = 0
    for i in range(root_start, root_start + root_count):
        state = g.flow_state[i]
        if g.state_expanded[state]:
            g.mark[state] = stamp
            frontier[top] = state
            top += 1
    order = np.empty(g.num_states, np.int64)
    count = 0
    while top > 0:
        top -= 1
        state = frontier[top]
        g.position[state] = count
        corner = g.corner_of_state[state]
        order[count] = corner
        count += 1
        for i in range(g.flow_start[corner], g.flow_start[corner] + g.flow_size[corner]):
            target = g.flow_state[i]
            if g.state_expanded[target] and g.mark[target] != stamp:
                g.mark[target] = stamp
                frontier[top] = target
                top += 1
    g.order = order[:count].copy()
    if count:
        return True
    set_corner_psi(g, np.empty(0))
    return False


@numba.njit(cache=True)
def corner_system(g: Graph) -> tuple[np.ndarray, np.ndarray]:
    """``(I - Ψ̄, Ψ̄_b0)`` of Eq. 4.17 over :func:`prepare_corner_psi`'s corners; ``Ψ̄[j, i]``: from i to j."""
    count = len(g.order)
    matrix, source = np.zeros((count, count)), np.zeros(count)
    for i in range(-1, count):
        origin = ROOT if i < 0 else g.order[i]
        for k in range(g.flow_start[origin], g.flow_start[origin] + g.flow_size[origin]):
            row = g.position[g.flow_state[k]]
            if row >= 0:
                if i < 0:
                    source[row] = g.flow_mass[k]
                else:
                    matrix[row, i] = g.flow_mass[k]  # one entry per pair
    for row in range(count):
        for column in range(count):
            matrix[row, column] = (1.0 if row == column else 0.0) - matrix[row, column]
    return matrix, source


# ----------------------------------------------------------- kept system
@numba.njit(cache=True)
def _fill_column(g: Graph, origin: int, column: int, rows_from: int, rows_to: int) -> None:
    """``A[rows_from:rows_to, column]`` of the kept system ``A = I - Ψ̄``, from ``origin``'s flow."""
    matrix = g.sys_matrix
    matrix[rows_from:rows_to, column] = 0.0
    if rows_from <= column < rows_to:
        matrix[column, column] = 1.0
    for k in range(g.flow_start[origin], g.flow_start[origin] + g.flow_size[origin]):
        row = g.sys_index[g.flow_state[k]]
        if rows_from <= row < rows_to:
            matrix[row, column] -= g.flow_mass[k]


@numba.njit(cache=True)
def _add_scaled(target: np.ndarray, factor: float, source: np.ndarray, size: int) -> None:
    """``target[:size] += factor * source[:size]`` (nothing for a zero factor)."""
    if factor != 0.0:
        for c in range(size):
            target[c] += factor * source[c]


@numba.njit(cache=True)
def _combine_rows(array: np.ndarray, size: int, weights: np.ndarray) -> np.ndarray:
    """``weights @ array[:size, :size]``, skipping zero weights (the weights are mostly zero)."""
    result = np.zeros(size)
    for k in range(size):
        _add_scaled(result, weights[k], array[k], size)
    return result


@numba.njit(cache=True)
def _combine_columns(array: np.ndarray, size: int, weights: np.ndarray) -> np.ndarray:
    """``array[:size, :size] @ weights``, reading each row at the nonzero weights only."""
    nonzero = np.flatnonzero(weights[:size])
    result = np.zeros(size)
    for r in range(size):
        row, total = array[r], 0.0
        for k in nonzero:
            total += row[k] * weights[k]
        result[r] = total
    return result


@numba.njit(cache=True)
def _add_outer(array: np.ndarray, size: int, left: np.ndarray, right: np.ndarray) -> None:
    """``array[:size, :size] += outer(left, right)``."""
    for r in range(size):
        _add_scaled(array[r], left[r], right, size)


@numba.njit(cache=True)
def _residual(g: Graph, size: int, solution: np.ndarray, source: np.ndarray) -> np.ndarray:
    """``Ψ̄_b0 - (I - Ψ̄) Ψ`` over the kept system, from the corners' flows (O(flow entries))."""
    residual = source - solution
    for i in range(size):
        origin = g.corner_of_state[g.sys_state[i]]
        weight = solution[i]
        for k in range(g.flow_start[origin], g.flow_start[origin] + g.flow_size[origin]):
            row = g.sys_index[g.flow_state[k]]
            if row >= 0:
                residual[row] += weight * g.flow_mass[k]
    return residual


@numba.njit(cache=True)
def _border_inverse(matrix: np.ndarray, inverse_t: np.ndarray, j: int) -> None:
    """Extends ``inverse_t`` (``M = A[:j, :j]^{-1}`` transposed) to ``A[:j + 1, :j + 1]`` (Schur complement).

    With ``A``'s new column ``c`` and row ``r`` and the pivot ``s = A[j, j] - r M c``:
    ``[[M + (M c)(r M) / s, -M c / s], [-r M / s, 1 / s]]``.
    """
    m_column = _combine_rows(inverse_t, j, matrix[:j, j].copy())  # M c
    row_m = _combine_columns(inverse_t, j, matrix[j, :j].copy())  # r M
    pivot = matrix[j, j]
    for k in range(j):
        pivot -= matrix[j, k] * m_column[k]
    row_m *= 1.0 / pivot
    _add_outer(inverse_t, j, row_m, m_column)
    inverse_t[j, :j] = -m_column / pivot
    inverse_t[:j, j] = -row_m
    inverse_t[j, j] = 1.0 / pivot


@numba.njit(cache=True)
def _reserve_system(g: Graph, size: int) -> None:
    """Grows the maintained system's matrices to ``size`` corners (doubling), keeping their contents."""
    held = g.sys_matrix.shape[0]
    if size <= held:
        return
    room, n = max(2 * held, size, 64), g.sys_size
    g.sys_matrix = _grown_square(g.sys_matrix, n, room)
    g.sys_inverse_t = _grown_square(g.sys_inverse_t, n, room)


@numba.njit(cache=True)
def _grown_square(array: np.ndarray, used: int, room: int) -> np.ndarray:
    """A ``[room, room]`` array holding ``array``'s leading ``[used, used]`` block."""
    grown = np.zeros((room, room))
    grown[:used, :used] = array[:used, :used]
    return grown


@numba.njit(cache=True)
def solve_corner_psi(g: Graph, minimum: int, tolerance: float) -> bool:
    """Eq. 4.17 from an inverse kept up to date across the search; ``False`` (nothing done) while it is small.

    Call after :func:`prepare_corner_psi` asked for a solve. Once ``minimum`` expanded corners
    are reachable under π̂, the planner keeps ``A = I - Ψ̄`` and ``M = A^{-1}`` over *every*
    expanded corner, in the order they were expanded (the unreachable ones solve to Ψ = 0: no
    path from the root reaches them), so that a solve costs O(n²) instead of an O(n³)
    factorisation: a corner whose flow changed changes one column of ``A``, a Sherman-Morrison
    update of ``M``; a newly expanded corner borders ``A`` with one row and column (``M``
    through the Schur complement); then ``Ψ = M Ψ̄_b0``, checked by its residual against the
    flows (O(flow entries)): ``M`` is recomputed from ``A`` if rounding has built up. On Tag,
    between two solves the system gains about half a corner and one old column changes at one
    solve in seven; a factorisation costs ≈ 0.6 ms at 226 corners.

    Args:
        g: the graph.
        minimum: the reachable expanded corners from which on the inverse is kept.
        tolerance: the largest residual, relative to the largest entry of Ψ (at least 1), before
            ``M`` is recomputed.

    Returns:
        Whether Ψ was set (then :func:`set_corner_psi` has run).
    """
    n = g.sys_size
    if n == 0 and len(g.order) < minimum:
        return False
    total = n
    for state in range(g.num_states):
        if g.state_expanded[state] and g.sys_index[state] < 0:
            g.sys_index[state] = total
            g.sys_state[total] = state
            total += 1
    _reserve_system(g, total)
    matrix, inverse_t = g.sys_matrix, g.sys_inverse_t  # M stored transposed: M v combines rows of Mᵀ
    for i in range(n):
        state = g.sys_state[i]
        origin = g.corner_of_state[state]
        if g.sys_dirty[state]:
            g.sys_dirty[state] = False
            old = matrix[:n, i].copy()
            _fill_column(g, origin, i, 0, n)
            delta = matrix[:n, i] - old
            if np.any(delta != 0.0):
                # A + δ e_iᵀ has the inverse M - (M δ)(e_iᵀ M) / (1 + (M δ)_i)
                m_delta = _combine_rows(inverse_t, n, delta)
                row_i = inverse_t[:n, i] * (-1.0 / (1.0 + m_delta[i]))
                _add_outer(inverse_t, n, row_i, m_delta)
        if total > n:  # its flow into the new corners: their rows
            _fill_column(g, origin, i, n, total)
    for j in range(n, total):
        state = g.sys_state[j]
        g.sys_dirty[state] = False
        _fill_column(g, g.corner_of_state[state], j, 0, total)
    for j in range(n, total):  # border M with the new corners one at a time
        _border_inverse(matrix, inverse_t, j)
    g.sys_size = total
    source = np.zeros(total)
    for k in range(g.flow_start[ROOT], g.flow_start[ROOT] + g.flow_size[ROOT]):
        row = g.sys_index[g.flow_state[k]]
        if row >= 0:
            source[row] += g.flow_mass[k]
    solution = _combine_rows(inverse_t, total, source)
    residual = _residual(g, total, solution, source)
    if np.abs(residual).max() > tolerance * max(1.0, np.abs(solution).max()):
        # rounding has built up in M (not seen on the thesis's domains): recompute it, bordering from scratch
        for j in range(total):
            _border_inverse(matrix, inverse_t, j)
        solution = _combine_rows(inverse_t, total, source)
        g.sys_refreshes += 1
    psi = np.empty(len(g.order))
    for p in range(len(g.order)):
        psi[p] = solution[g.sys_index[g.corner_state[g.order[p]]]]
    set_corner_psi(g, psi)
    return True


@numba.njit(cache=True)
def set_corner_psi(g: Graph, psi: np.ndarray) -> None:
    """Completes the corner solution from the expanded corners' ``psi``: the unexpanded corners' Ψ.

    An unexpanded corner sums, in the order of the (origin, target) pairs, the origins' Ψ times
    their direct-path weights into it; the corners are listed in order of first appearance.
    """
    stamp = next_stamp(g)
    leaves = np.empty(g.num_states, np.int64)
    count = 0
    for i in range(-1, len(g.order)):
        origin = ROOT if i < 0 else g.order[i]
        for k in range(g.flow_start[origin], g.flow_start[origin] + g.flow_size[origin]):
            state = g.flow_state[k]
            if g.position[state] < 0:
                if g.mark[state] != stamp:
                    g.mark[state] = stamp
                    g.scratch_mass[state] = 0.0
                    leaves[count] = state
                    count += 1
                g.scratch_mass[state] += g.flow_mass[k] if i < 0 else psi[i] * g.flow_mass[k]
    g.leaf_states = leaves[:count].copy()
    g.leaf_psi = np.empty(count)
    for i in range(count):
        g.leaf_psi[i] = g.scratch_mass[g.leaf_states[i]]
    g.psi = psi.copy()
    g.solved = True
