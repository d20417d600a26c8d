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
reward 1, then no new package with probability ``stop``, else a new one in W with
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

from torchrl_statebelief.planning.pomdp import TabularPOMDP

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
    stop: float = 1 / 3,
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
        stop: probability ``e`` that no new package appears after a delivery.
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
    for name, value in (("fail", fail), ("transfer", transfer), ("stop", stop)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1], got {value}.")
    width = 2 * n - 1
    delivery_column = n - 1 if delivery_column is None else delivery_column
    if not 0 <= delivery_column < width:
        raise ValueError(f"delivery_column must lie in [0, {width}), got {delivery_column}.")
    if exit_row not in (2, 3, 4):
        raise ValueError(f"exit_row must be a room row (2, 3 or 4), got {exit_row}.")

    cells = [(row, col) for row in range(2) for col in range(0, width, 2)]
    cells += [(row, col) for row in range(2, 5) for col in range(width)]
    delivery = (5, delivery_column)
    cells.append(delivery)
    cell_index = {cell: i for i, cell in enumerate(cells)}
    start = (4, delivery_column) if start is None else tuple(start)
    if start not in cell_index or start == delivery:
        raise ValueError(f"start {start} is not a room or corridor cell.")

    # Package status: 0..n-1 at pickup i, then waiting area, carried, none left.
    waiting, carried, none_left = n, n + 1, n + 2
    statuses = n + 3
    num_positions = len(cells)
    exit_state = num_positions * statuses
    num_states = exit_state + 1

    def state(cell: tuple[int, int], status: int) -> int:
        return cell_index[cell] * statuses + status

    def pickup_above(cell: tuple[int, int]) -> int | None:
        row, col = cell
        return col // 2 if row == 0 else None

    def walls(cell: tuple[int, int]) -> int:
        row, col = cell
        count = 0
        for delta in _DELTAS:
            neighbour = (row + delta[0], col + delta[1])
            if neighbour in cell_index:
                continue
            if cell == (exit_row, width - 1) and delta == _DELTAS[_RIGHT]:
                continue
            count += 1
        return count

    after_delivery = {none_left: stop, waiting: (1 - stop) * (1 - transfer)}
    package_drift = {waiting: 1 - transfer}
    for pickup in range(n):
        after_delivery[pickup] = (1 - stop) * transfer / n
        package_drift[pickup] = transfer / n

    transition = np.zeros((4, num_states, num_states))
    reward = np.zeros((num_states, 4))
    observation = np.zeros((4, num_states, 5))
    for cell in cells:
        for status in range(statuses):
            source = state(cell, status)
            drift = package_drift if status == waiting else {status: 1.0}
            for action, delta in enumerate(_DELTAS):
                target = (cell[0] + delta[0], cell[1] + delta[1])
                outcomes: list[tuple[float, tuple[int, int] | None, dict[int, float], float]] = []
                if action == _UP and pickup_above(cell) is not None and status == pickup_above(cell):
                    outcomes.append((1.0, cell, {carried: 1.0}, 0.0))
                elif target == delivery:
                    delivered = status == carried
                    outcomes.append((1.0, delivery, after_delivery if delivered else drift, 1.0 if delivered else 0.0))
                elif action == _RIGHT and cell == (exit_row, width - 1):
                    outcomes.append((1.0 - fail, None, {}, 1.0))
                    outcomes.append((fail, cell, drift, 0.0))
                elif target in cell_index:
                    outcomes.append((1.0 - fail, target, drift, 0.0))
                    outcomes.append((fail, cell, drift, 0.0))
                else:
                    outcomes.append((1.0, cell, drift, 0.0))
                for probability, next_cell, next_status, gain in outcomes:
                    reward[source, action] += probability * gain
                    if next_cell is None:
                        transition[action, source, exit_state] += probability
                        continue
                    for status_after, status_probability in next_status.items():
                        transition[action, source, state(next_cell, status_after)] += probability * status_probability

    for cell in cells:
        for status in range(statuses):
            target = state(cell, status)
            observation[:, target, walls(cell)] = 1.0
            if cell == delivery:
                observation[_DOWN, target] = 0.0
                observation[_DOWN, target, _SPECIAL_OBSERVATION] = 1.0
            if pickup_above(cell) is not None and status == carried:
                observation[_UP, target] = 0.0
                observation[_UP, target, _SPECIAL_OBSERVATION] = 1.0
    observation[:, exit_state, 0] = 1.0
    transition[:, exit_state, exit_state] = 1.0

    initial_belief = np.zeros(num_states)
    for pickup in range(n):
        initial_belief[state(start, pickup)] = 1.0 / n
    terminal = np.zeros(num_states, dtype=bool)
    terminal[exit_state] = True
    return TabularPOMDP(transition, observation, reward, discount, initial_belief, terminal)
