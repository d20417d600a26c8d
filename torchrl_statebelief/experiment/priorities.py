"""Proportional prioritized replay [PER] over the slots of a replay buffer's storage, in torch.

Slot ``i`` holds priority ``p_i = (δ_i + ε)^α`` (``δ_i``: its last TD error); a new item gets the
largest priority seen so far, so that it is replayed at least once soon. A sample draws slot ``i``
with probability ``P(i) = p_i / Σ_k p_k`` and weighs it by ``w_i = (N P(i))^(-β) / max_k w_k``
(``N``: items stored; the maximum is over the stored items), the importance-sampling correction
that ``β = 1`` makes exact. TorchRL's ``PrioritizedSampler`` computes the same with a C++ segment
tree; this one needs no extension and draws from torch's global generator, so a run's sampling is
reproducible and checkpointed with the RNG states. A draw costs ``O(N)``: 5000 episodes take
microseconds next to an update.

Example:
    >>> priorities = ProportionalPriorities(4, alpha=1.0, eps=0.0)
    >>> priorities.add(torch.arange(4))
    >>> priorities.update(torch.arange(4), torch.tensor([1.0, 1.0, 2.0, 0.0]))
    >>> priorities.probabilities(4).tolist()
    [0.25, 0.25, 0.5, 0.0]
    >>> index, weight = priorities.sample(3, size=4, beta=1.0)
    >>> bool((index != 3).all()), weight.max().item() == 1.0
    (True, True)
"""

from __future__ import annotations

import math

import torch

__all__ = ["ProportionalPriorities"]


def _check_unit(name: str, value: float, *, low_open: bool = False) -> float:
    value = float(value)
    if not (0.0 < value <= 1.0 if low_open else 0.0 <= value <= 1.0):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}.")
    return value


class ProportionalPriorities:
    """The priorities of ``capacity`` storage slots and the prioritized draw over the first ``size``.

    Args:
        capacity: storage slots.

    Keyword Args:
        alpha: how much the priorities count (``0``: uniform). Defaults to 0.6 [PER].
        eps: added to every TD error, so that no stored item is never drawn. Defaults to 1e-6.
    """

    def __init__(self, capacity: int, *, alpha: float = 0.6, eps: float = 1e-6) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer; got {capacity!r}.")
        self.alpha = _check_unit("alpha", alpha)
        if not math.isfinite(float(eps)) or float(eps) < 0:
            raise ValueError(f"eps must be a finite non-negative number, got {eps!r}.")
        self.eps = float(eps)
        self.priorities = torch.zeros(capacity, dtype=torch.float64)
        self.max_priority = 1.0

    def add(self, index: torch.Tensor) -> None:
        """New items in slots ``index``: they get the largest priority seen so far."""
        self.priorities[index] = self.max_priority

    def update(self, index: torch.Tensor, td_error: torch.Tensor) -> None:
        """Slots ``index`` were replayed with (non-negative) TD errors ``td_error``."""
        error = td_error.detach().to(torch.float64).reshape(-1)
        if error.shape[0] != index.reshape(-1).shape[0]:
            raise ValueError(
                f"update: {index.numel()} slots but {error.shape[0]} TD errors; give one per sampled item."
            )
        if not bool(torch.isfinite(error).all()) or bool((error < 0).any()):
            raise ValueError("update: the TD errors must be finite and non-negative (|target - prediction|).")
        priority = (error + self.eps).pow(self.alpha)
        self.priorities[index.reshape(-1)] = priority
        self.max_priority = max(self.max_priority, float(priority.max()))

    def probabilities(self, size: int) -> torch.Tensor:
        """``P(i)`` of the first ``size`` slots (the stored items)."""
        stored = self.priorities[:size]
        total = stored.sum()
        if size < 1 or not bool(total > 0):
            raise RuntimeError("ProportionalPriorities: nothing to draw (no stored item has a priority).")
        return stored / total

    def sample(self, n: int, *, size: int, beta: float) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` slots drawn with replacement among the first ``size`` and their weights ``w_i`` (float32)."""
        beta = _check_unit("beta", beta)
        probabilities = self.probabilities(size)
        index = torch.multinomial(probabilities, n, replacement=True)
        smallest = probabilities[probabilities > 0].min()
        weight = (probabilities[index] / smallest).pow(-beta)  # (N P(i))^-β / (N min P)^-β
        return index, weight.to(torch.float32)

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        """The priorities and the largest one seen."""
        return {"priorities": self.priorities.clone(), "max_priority": self.max_priority}

    def load_state_dict(self, state_dict: dict[str, torch.Tensor | float]) -> None:
        """Restores :meth:`state_dict` (of the same capacity)."""
        saved = state_dict["priorities"]
        if saved.shape != self.priorities.shape:
            raise ValueError(
                f"ProportionalPriorities.load_state_dict: {saved.shape[0]} slots saved, "
                f"{self.priorities.shape[0]} here; build the buffer with the capacity it was saved with."
            )
        self.priorities = saved.clone().to(torch.float64)
        self.max_priority = float(state_dict["max_priority"])
