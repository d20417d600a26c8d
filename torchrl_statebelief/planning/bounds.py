"""Offline value bounds as alpha-vector sets: blind (lower), QMDP, FIB and FIB-SR (upper).

Every function iterates its Bellman-type operator from a constant that is itself a bound
(``min(0, R_min)/(1-γ)`` for lower bounds, ``max(0, R_max)/(1-γ)`` for upper bounds; the 0
only matters when terminal states, valued 0, exist). The operators are monotone, so each
iterate is a valid bound, and stopping at the tolerance keeps it valid.

Validity for a POMDP-SR ⟨P, c⟩ (thesis §4.6), with ``phase=0`` the belief before the request
decision and ``phase=1`` the belief after declining:

========================  ===========================  ==============================================
bound                     plain POMDP                  POMDP-SR
========================  ===========================  ==============================================
``blind(P)``              lower                        lower (a never-request policy), both phases
``qmdp(P)``               upper                        upper at phase 1 only: at phase 0 the plain
                                                       ``max_a b·α_a`` can fall below the SR value
``qmdp_sr(P)``            upper                        upper at both phases: phase 0 is valued
                                                       ``b·V_MDP`` (Lemma 4.3's equivalent-POMDP sense)
``fib(P)``                upper                        **not** a bound (Lemma 4.4)
``fib_sr(P, c)``          —                            upper at both phases (FIB plus α_c, Eq. 4.20)
========================  ===========================  ==============================================
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from torchrl_statebelief.pomdp.model import TabularPOMDP

__all__ = ["REQUEST_VECTOR", "AlphaVectors", "blind", "fib", "fib_sr", "qmdp", "qmdp_sr"]

REQUEST_VECTOR = -1
"""Action tag of an alpha vector that values requesting the state (α_c in FIB-SR)."""

_DEFAULT_TOL = 1e-6
_DEFAULT_MAX_ITERATIONS = 100_000


@dataclass(frozen=True)
class AlphaVectors:
    """A piecewise-linear bound ``V(b) = max_k ⟨b, α_k⟩``.

    Attributes:
        alphas: ``[K, S]`` float64 alpha vectors.
        actions: ``[K]`` the action each vector belongs to; ``REQUEST_VECTOR`` (-1) tags the
            vector that values requesting the state.
        kind: ``"lower"`` or ``"upper"``.
        name: which construction produced it (``"blind"``, ``"qmdp"``, ...).
        iterations: iterations run.
        residual: largest change of the last iteration.
        converged: whether ``residual`` fell to the tolerance.
    """

    alphas: np.ndarray
    actions: np.ndarray
    kind: str
    name: str
    iterations: int
    residual: float
    converged: bool

    def value(self, belief: Any, *, phase: int = 0) -> Any:
        """The bound at ``belief`` ``[..., S]`` (array or tensor; batched beliefs allowed).

        Args:
            belief: probability vector(s) over states.

        Keyword Args:
            phase: 0 (default) uses every vector; 1, the belief after declining a
                request, leaves the request vectors out.

        Returns:
            A float for one belief, else an array (a tensor for tensor input) of shape ``[...]``.
        """
        if phase not in (0, 1):
            raise ValueError(f"phase must be 0 or 1, got {phase}.")
        alphas = self.alphas if phase == 0 else self.alphas[self.actions != REQUEST_VECTOR]
        if isinstance(belief, torch.Tensor):
            return (belief.to(torch.float64) @ torch.from_numpy(alphas.copy()).T.to(belief.device)).amax(-1)
        values = (np.asarray(belief, np.float64) @ alphas.T).max(-1)
        return float(values) if values.ndim == 0 else values

    def action_alphas(self) -> np.ndarray:
        """``[A, S]``: the vector of each environment action (request vectors left out)."""
        keep = self.actions != REQUEST_VECTOR
        order = np.argsort(self.actions[keep], kind="stable")
        return self.alphas[keep][order]


def _require_unrestricted(pomdp: TabularPOMDP, name: str) -> None:
    if not bool(pomdp.legal_actions.all()):
        raise ValueError(
            f"{name} needs a model where every action is legal everywhere. For a POMDP-SR, compute "
            "bounds on the base POMDP (fib_sr(base, cost), qmdp_sr(base), blind(base)) and read "
            "phase-0 or phase-1 values with AlphaVectors.value(belief, phase=...)."
        )


def _initial_value(pomdp: TabularPOMDP, kind: str) -> float:
    r_min, r_max = pomdp.reward_bounds()
    has_terminal = bool(pomdp.terminal.any())
    if kind == "lower":
        return (min(0.0, r_min) if has_terminal else r_min) / (1.0 - pomdp.discount)
    return (max(0.0, r_max) if has_terminal else r_max) / (1.0 - pomdp.discount)


def _to_csr(matrix: torch.Tensor) -> torch.Tensor:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return matrix.coalesce().to_sparse_csr()


def _transition_matrix(pomdp: TabularPOMDP) -> torch.Tensor:
    """``[A * S, S]`` sparse CSR of ``P(s' | s, a)``, row ``a * S + s``."""
    transition, _, _ = pomdp.arrays()
    return _to_csr(torch.from_numpy(transition.reshape(-1, pomdp.num_states)).to_sparse())


def _informed_matrix(pomdp: TabularPOMDP) -> torch.Tensor:
    """``[A * S * O, S]`` sparse CSR of ``P(s', o | s, a)``, row ``(a * S + s) * O + o``."""
    transition, observation, _ = pomdp.arrays()
    num_states, num_obs = pomdp.num_states, pomdp.num_observations
    actions, states, next_states = np.nonzero(transition)
    observation_probs = observation[actions, next_states]  # [E, O]
    entry, obs = np.nonzero(observation_probs)
    values = transition[actions[entry], states[entry], next_states[entry]] * observation_probs[entry, obs]
    rows = (actions[entry] * num_states + states[entry]) * num_obs + obs
    indices = torch.from_numpy(np.stack([rows, next_states[entry]]))
    size = (pomdp.num_actions * num_states * num_obs, num_states)
    return _to_csr(torch.sparse_coo_tensor(indices, torch.from_numpy(values), size, check_invariants=False))


def _iterate(
    step, alphas: torch.Tensor, *, tol: float, max_iterations: int
) -> tuple[torch.Tensor, int, float]:
    residual = float("inf")
    iterations = 0
    while iterations < max_iterations and residual > tol:
        updated = step(alphas)
        residual = float((updated - alphas).abs().max())
        alphas = updated
        iterations += 1
    return alphas, iterations, residual


def _result(
    alphas: torch.Tensor,
    actions: np.ndarray,
    kind: str,
    name: str,
    iterations: int,
    residual: float,
    tol: float,
) -> AlphaVectors:
    array = alphas.numpy()
    array.setflags(write=False)
    return AlphaVectors(array, actions, kind, name, iterations, residual, residual <= tol)


def blind(
    pomdp: TabularPOMDP, *, tol: float = _DEFAULT_TOL, max_iterations: int = _DEFAULT_MAX_ITERATIONS
) -> AlphaVectors:
    """Blind-policy lower bound (Hauskrecht 1997): α_a is the value of always taking ``a``.

    ``α_a(s) = R(s, a) + γ Σ_s' P(s' | s, a) α_a(s')``.

    Examples:
        >>> from torchrl_statebelief.pomdp.domains import tag
        >>> round(blind(tag()).value(tag().initial_belief.numpy()), 4)
        -20.0
    """
    _require_unrestricted(pomdp, "blind")
    num_actions, num_states, gamma = pomdp.num_actions, pomdp.num_states, pomdp.discount
    matrix = _transition_matrix(pomdp)
    reward = pomdp.reward.T.contiguous()  # [A, S]
    live = (~pomdp.terminal).to(torch.float64)
    action_index = torch.arange(num_actions).repeat_interleave(num_states)

    def step(alphas: torch.Tensor) -> torch.Tensor:
        next_values = (matrix @ alphas.T)[torch.arange(num_actions * num_states), action_index]
        return (reward + gamma * next_values.view(num_actions, num_states)) * live

    start = torch.full((num_actions, num_states), _initial_value(pomdp, "lower"), dtype=torch.float64) * live
    alphas, iterations, residual = _iterate(step, start, tol=tol, max_iterations=max_iterations)
    return _result(alphas, np.arange(num_actions), "lower", "blind", iterations, residual, tol)


def _qmdp_alphas(pomdp: TabularPOMDP, tol: float, max_iterations: int) -> tuple[torch.Tensor, int, float]:
    num_actions, num_states, gamma = pomdp.num_actions, pomdp.num_states, pomdp.discount
    matrix = _transition_matrix(pomdp)
    reward = pomdp.reward.T.contiguous()
    live = (~pomdp.terminal).to(torch.float64)

    def step(alphas: torch.Tensor) -> torch.Tensor:
        state_values = alphas.amax(0)
        return (reward + gamma * (matrix @ state_values).view(num_actions, num_states)) * live

    start = torch.full((num_actions, num_states), _initial_value(pomdp, "upper"), dtype=torch.float64) * live
    return _iterate(step, start, tol=tol, max_iterations=max_iterations)


def qmdp(
    pomdp: TabularPOMDP, *, tol: float = _DEFAULT_TOL, max_iterations: int = _DEFAULT_MAX_ITERATIONS
) -> AlphaVectors:
    """QMDP upper bound (Eq. 4.18): α_a = Q_MDP(·, a) of the underlying MDP.

    For a POMDP-SR it is valid only after the request decision (``phase=1``); use
    :func:`qmdp_sr` for beliefs before it.
    """
    _require_unrestricted(pomdp, "qmdp")
    alphas, iterations, residual = _qmdp_alphas(pomdp, tol, max_iterations)
    return _result(alphas, np.arange(pomdp.num_actions), "upper", "qmdp", iterations, residual, tol)


def qmdp_sr(
    pomdp: TabularPOMDP, *, tol: float = _DEFAULT_TOL, max_iterations: int = _DEFAULT_MAX_ITERATIONS
) -> AlphaVectors:
    """QMDP in the form that bounds a POMDP-SR at both phases (Lemma 4.3).

    Adds the request vector ``V_MDP = max_a α_a`` to the QMDP vectors: before the request
    decision a belief is valued ``b·V_MDP`` (the value with the state known, which no
    request policy can beat, whatever the cost); after declining, ``max_a b·α_a``.

    Examples:
        >>> import numpy as np
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> two_state = TabularPOMDP(np.full((2, 2, 2), 0.5), np.ones((2, 2, 1)),
        ...                          np.array([[1.0, -1.0], [-1.0, 1.0]]), 0.9, [0.5, 0.5])
        >>> plain, sr_valid = qmdp(two_state), qmdp_sr(two_state)
        >>> round(plain.value([0.5, 0.5]), 6), round(sr_valid.value([0.5, 0.5]), 6)
        (9.0, 10.0)
    """
    _require_unrestricted(pomdp, "qmdp_sr")
    alphas, iterations, residual = _qmdp_alphas(pomdp, tol, max_iterations)
    with_request = torch.cat([alphas, alphas.amax(0, keepdim=True)])
    actions = np.append(np.arange(pomdp.num_actions), REQUEST_VECTOR)
    return _result(with_request, actions, "upper", "qmdp_sr", iterations, residual, tol)


def _fib_alphas(pomdp: TabularPOMDP, cost: float | None, tol: float, max_iterations: int):
    num_actions, num_states, num_obs, gamma = (
        pomdp.num_actions,
        pomdp.num_states,
        pomdp.num_observations,
        pomdp.discount,
    )
    matrix = _informed_matrix(pomdp)
    reward = pomdp.reward.T.contiguous()
    live = (~pomdp.terminal).to(torch.float64)

    def action_step(vectors: torch.Tensor) -> torch.Tensor:
        best = (matrix @ vectors.T).amax(-1).view(num_actions, num_states, num_obs).sum(-1)
        return (reward + gamma * best) * live

    if cost is None:
        step = action_step
        rows = num_actions
    else:

        def step(vectors: torch.Tensor) -> torch.Tensor:
            action_alphas = action_step(vectors)
            request = (action_alphas.amax(0, keepdim=True) - cost) * live
            return torch.cat([action_alphas, request])

        rows = num_actions + 1
    start = torch.full((rows, num_states), _initial_value(pomdp, "upper"), dtype=torch.float64) * live
    return _iterate(step, start, tol=tol, max_iterations=max_iterations)


def fib(
    pomdp: TabularPOMDP, *, tol: float = _DEFAULT_TOL, max_iterations: int = _DEFAULT_MAX_ITERATIONS
) -> AlphaVectors:
    """Fast Informed Bound (Hauskrecht 2000, Eq. 4.19); tighter than QMDP, **not** valid for POMDP-SRs.

    ``α_a(s) = R(s, a) + γ Σ_o max_k Σ_s' P(s' | s, a) O(o | s', a) α_k(s')``.
    """
    _require_unrestricted(pomdp, "fib")
    alphas, iterations, residual = _fib_alphas(pomdp, None, tol, max_iterations)
    return _result(alphas, np.arange(pomdp.num_actions), "upper", "fib", iterations, residual, tol)


def fib_sr(
    pomdp: TabularPOMDP,
    cost: float,
    *,
    tol: float = _DEFAULT_TOL,
    max_iterations: int = _DEFAULT_MAX_ITERATIONS,
) -> AlphaVectors:
    """FIB-SR upper bound of the POMDP-SR ⟨pomdp, cost⟩ (thesis §4.6.3).

    FIB over ``Γ = {α_a} ∪ {α_c}`` alternated with ``α_c(s) = -c + max_a α_a(s)`` (Eq. 4.20).
    ``value(b)`` bounds the belief before the request decision, ``value(b, phase=1)`` after
    declining.

    Raises:
        ValueError: ``cost`` is not a positive, finite number.
    """
    if not cost > 0.0 or not np.isfinite(cost):
        raise ValueError(
            f"fib_sr: cost (the state-request cost c) must be a positive, finite number, got {cost!r}: a "
            "request is paid for, never rewarded."
        )
    _require_unrestricted(pomdp, "fib_sr")
    alphas, iterations, residual = _fib_alphas(pomdp, float(cost), tol, max_iterations)
    actions = np.append(np.arange(pomdp.num_actions), REQUEST_VECTOR)
    return _result(alphas, actions, "upper", "fib_sr", iterations, residual, tol)
