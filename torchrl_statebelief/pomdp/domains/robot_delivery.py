"""RobotDelivery (thesis §4.7.1), the POMDP-SR domain where a state request has to be timed.

The thesis describes the domain in prose only. This is the layout built from that text;
every choice the text leaves open is a keyword argument or stated below, and it yields the
thesis's state counts exactly (133 / 305 / 541 for 3 / 5 / 7 corridors).

Layout for ``n`` corridors (row 0 at the top)::

    P . P . P          pickup points (not cells: the agent "goes up into" them)
    #   #   #          corridors: columns 0, 2, ..., 2n-2, rows 0-1 (two cells each)
    #   #   #
    . . . . .  E       main room: rows 2-4, columns 0 .. 2n-2 (2n+1 long with its walls);
    . . . . .          E, the exit, lies beyond the room's right wall on ``exit_row``
    . . A . .
        D              D, the delivery cell, below the room at ``delivery_column``

Agent positions: ``3(2n-1)`` room cells + ``2n`` corridor cells + D = ``8n - 2``. Package
status: at pickup point ``i`` (n values), in the waiting area W, carried, or none left
(no package will spawn again): ``n + 3``. With the absorbing exit state that is
``(8n - 2)(n + 3) + 1`` states.

Dynamics per step: a move fails (the agent stays) with probability ``fail``, except a move
up into a pickup point holding the package (the agent picks it up and stays in the
corridor) or down into D (no failure). Entering D while carrying delivers the package:
reward 1, then no new package with probability ``1 / expected_packages`` (the thesis's ``e = 1/3``, "an
expected number of 3 packages per episode"), else a new one in W with
probability ``1 - transfer`` or at a uniformly chosen pickup point with probability
``transfer``. A package in W moves to a uniform pickup point with probability ``transfer``
each step. Moving right from the room cell next to E exits (reward 1, episode ends); that
move can fail too. Observations: 0-3 count the walls around the agent's new cell (pickup
points count as walls), 4 is seen after going up into the pickup point that held the
package and after any move down into D. The start is cell A with the package at a
uniformly chosen pickup point.
"""

from __future__ import annotations

import numpy as np

from torchrl_statebelief.pomdp.model import TabularPOMDP

__all__ = ["ROBOT_DELIVERY_ACTIONS", "robot_delivery", "robot_delivery_state_count"]

ROBOT_DELIVERY_ACTIONS = ("up", "down", "left", "right")
_DELTAS = ((-1, 0), (1, 0), (0, -1), (0, 1))
_UP, _DOWN, _RIGHT = 0, 1, 3
_SPECIAL_OBSERVATION = 4


def robot_delivery_state_count(n_corridors: int) -> int:
    """``(8n - 2)(n + 3) + 1``: 133, 305 and 541 for 3, 5 and 7 corridors."""
    return (8 * n_corridors - 2) * (n_corridors + 3) + 1


def robot_delivery(
    n_corridors: int = 3,
    fail: float = 0.1,
    transfer: float = 0.8,
    expected_packages: float = 3.0,
    discount: float = 0.99,
    *,
    start: tuple[int, int] | None = None,
    delivery_column: int | None = None,
    exit_row: int = 3,
) -> TabularPOMDP:
    """The RobotDelivery POMDP with ``n_corridors`` corridors (layout in the module docstring).

    Args:
        n_corridors: number of corridors ``n`` (at least 2).
        fail: probability ``f`` that a move fails.
        transfer: probability ``t`` of a package moving from W to a pickup point per step,
            and of a new package appearing directly at a pickup point.
        expected_packages: the expected number of packages per episode: no new package appears after a
            delivery with probability ``1 / expected_packages`` (at least 1; the thesis's tables: 3).
        discount: γ.

    Keyword Args:
        start: the agent's start cell ``(row, column)``; defaults to the bottom room row,
            above D.
        delivery_column: room column above D; defaults to the middle column ``n - 1``.
        exit_row: room row (2, 3 or 4) whose right end leads to the exit. Defaults to 3.

    Examples:
        >>> pomdp = robot_delivery(3)
        >>> pomdp.num_states, pomdp.num_actions, pomdp.num_observations
        (133, 4, 5)
    """
    n = int(n_corridors)
    if n < 2:
        raise ValueError(f"n_corridors must be at least 2, got {n_corridors}.")
    for name, value in (("fail", fail), ("transfer", transfer)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1], got {value}.")
    if not 1.0 <= expected_packages < float("inf"):
        raise ValueError(
            f"expected_packages must be a finite number >= 1 (one package at least), got {expected_packages}."
        )
    stop = 1.0 / expected_packages
    width = 2 * n - 1
    delivery_column = n - 1 if delivery_column is None else delivery_column
    if not 0 <= delivery_column < width:
        raise ValueError(f"delivery_column must lie in [0, {width}), got {delivery_column}.")
    if exit_row not in (2, 3, 4):
        raise ValueError(f"exit_row must be a room row (2, 3 or 4), got {exit_row}.")
    layout = _Layout(n, delivery_column, exit_row)
    start = (4, delivery_column) if start is None else tuple(start)
    if start not in layout.cell_index or start == layout.delivery:
        raise ValueError(f"start {start} is not a room or corridor cell.")

    transition, reward = _dynamics(layout, fail, transfer, stop)
    observation = _observations(layout)
    transition[:, layout.exit_state, layout.exit_state] = 1.0

    initial_belief = np.zeros(layout.num_states)
    for pickup in range(n):
        initial_belief[layout.state(start, pickup)] = 1.0 / n
    terminal = np.zeros(layout.num_states, dtype=bool)
    terminal[layout.exit_state] = True
    return TabularPOMDP(transition, observation, reward, discount, initial_belief, terminal)


class _Layout:
    """The cells of RobotDelivery with ``n`` corridors and its states (cell × package status, the exit)."""

    def __init__(self, n: int, delivery_column: int, exit_row: int) -> None:
        width = 2 * n - 1
        cells = [(row, col) for row in range(2) for col in range(0, width, 2)]
        cells += [(row, col) for row in range(2, 5) for col in range(width)]
        self.delivery = (5, delivery_column)
        cells.append(self.delivery)
        self.n, self.width, self.exit_row, self.cells = n, width, exit_row, cells
        self.cell_index = {cell: i for i, cell in enumerate(cells)}
        # Package status: 0..n-1 at pickup i, then waiting area, carried, none left.
        self.waiting, self.carried, self.none_left = n, n + 1, n + 2
        self.statuses = n + 3
        self.exit_state = len(cells) * self.statuses
        self.num_states = self.exit_state + 1

    def state(self, cell: tuple[int, int], status: int) -> int:
        """The index of the state: the agent at ``cell``, the package at ``status``."""
        return self.cell_index[cell] * self.statuses + status

    @staticmethod
    def pickup_above(cell: tuple[int, int]) -> int | None:
        """The pickup point a move up from ``cell`` goes into, or ``None``."""
        row, col = cell
        return col // 2 if row == 0 else None

    def is_exit_cell(self, cell: tuple[int, int]) -> bool:
        """Whether moving right from ``cell`` leaves the room through the exit."""
        return cell == (self.exit_row, self.width - 1)

    def walls(self, cell: tuple[int, int]) -> int:
        """How many walls surround ``cell`` (pickup points count as walls, the exit does not)."""
        row, col = cell
        count = 0
        for delta in _DELTAS:
            neighbour = (row + delta[0], col + delta[1])
            if neighbour in self.cell_index:
                continue
            if self.is_exit_cell(cell) and delta == _DELTAS[_RIGHT]:
                continue
            count += 1
        return count


_Outcome = tuple[float, tuple[int, int] | None, dict[int, float], float]
"""``(probability, next cell or None for the exit, next package status distribution, reward)``."""


def _dynamics(layout: _Layout, fail: float, transfer: float, stop: float) -> tuple[np.ndarray, np.ndarray]:
    """``transition [4, S, S]`` (the exit state's row left empty) and ``reward [S, 4]``."""
    n, waiting, num_states = layout.n, layout.waiting, layout.num_states
    after_delivery = {layout.none_left: stop, waiting: (1 - stop) * (1 - transfer)}
    package_drift = {waiting: 1 - transfer}
    for pickup in range(n):
        after_delivery[pickup] = (1 - stop) * transfer / n
        package_drift[pickup] = transfer / n

    transition = np.zeros((4, num_states, num_states))
    reward = np.zeros((num_states, 4))
    for cell in layout.cells:
        for status in range(layout.statuses):
            source = layout.state(cell, status)
            drift = package_drift if status == waiting else {status: 1.0}
            for action, delta in enumerate(_DELTAS):
                outcomes = _move_outcomes(layout, cell, status, action, delta, fail, drift, after_delivery)
                for probability, next_cell, next_status, gain in outcomes:
                    reward[source, action] += probability * gain
                    if next_cell is None:
                        transition[action, source, layout.exit_state] += probability
                        continue
                    for status_after, status_probability in next_status.items():
                        transition[action, source, layout.state(next_cell, status_after)] += (
                            probability * status_probability
                        )
    return transition, reward


def _move_outcomes(
    layout: _Layout,
    cell: tuple[int, int],
    status: int,
    action: int,
    delta: tuple[int, int],
    fail: float,
    drift: dict[int, float],
    after_delivery: dict[int, float],
) -> list[_Outcome]:
    """What the move ``action`` from ``cell`` with the package at ``status`` can lead to."""
    target = (cell[0] + delta[0], cell[1] + delta[1])
    outcomes: list[_Outcome] = []
    if action == _UP and layout.pickup_above(cell) is not None and status == layout.pickup_above(cell):
        outcomes.append((1.0, cell, {layout.carried: 1.0}, 0.0))
    elif target == layout.delivery:
        delivered = status == layout.carried
        outcomes.append(
            (1.0, layout.delivery, after_delivery if delivered else drift, 1.0 if delivered else 0.0)
        )
    elif action == _RIGHT and layout.is_exit_cell(cell):
        outcomes.append((1.0 - fail, None, {}, 1.0))
        outcomes.append((fail, cell, drift, 0.0))
    elif target in layout.cell_index:
        outcomes.append((1.0 - fail, target, drift, 0.0))
        outcomes.append((fail, cell, drift, 0.0))
    else:
        outcomes.append((1.0, cell, drift, 0.0))
    return outcomes


def _observations(layout: _Layout) -> np.ndarray:
    """``observation [4, S, 5]``: the wall count of the new cell, or the special observation."""
    observation = np.zeros((4, layout.num_states, 5))
    for cell in layout.cells:
        for status in range(layout.statuses):
            target = layout.state(cell, status)
            observation[:, target, layout.walls(cell)] = 1.0
            if cell == layout.delivery:
                observation[_DOWN, target] = 0.0
                observation[_DOWN, target, _SPECIAL_OBSERVATION] = 1.0
            if layout.pickup_above(cell) is not None and status == layout.carried:
                observation[_UP, target] = 0.0
                observation[_UP, target, _SPECIAL_OBSERVATION] = 1.0
    observation[:, layout.exit_state, 0] = 1.0
    return observation
