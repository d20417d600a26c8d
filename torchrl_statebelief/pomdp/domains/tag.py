"""Tag (Pineau et al. 2003), the standard model with the tagged states collapsed into one (842 states)."""

from __future__ import annotations

import numpy as np

from torchrl_statebelief.pomdp.model import TabularPOMDP

__all__ = ["TAG_ACTIONS", "TAG_CELLS", "tag"]

TAG_CELLS: tuple[tuple[int, int], ...] = tuple(
    [(row, col) for row in range(3) for col in range(5, 8)]
    + [(row, col) for row in range(3, 5) for col in range(10)]
)
"""The 29 cells as ``(row, column)``; row 0 is the top, north is ``row - 1``."""
TAG_ACTIONS = ("north", "south", "east", "west", "tag")
_MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, 1), 3: (0, -1)}
_MOVE_REWARD, _TAG_MISS, _TAG_HIT = -1.0, -10.0, 10.0


def _step(cell: int, delta: tuple[int, int], index: dict[tuple[int, int], int]) -> int:
    row, col = TAG_CELLS[cell]
    return index.get((row + delta[0], col + delta[1]), cell)


def _opponent_moves(robot: int, opponent: int, index: dict[tuple[int, int], int]) -> dict[int, float]:
    """Where the opponent goes, away from the robot's position before the robot moves."""
    robot_row, robot_col = TAG_CELLS[robot]
    row, col = TAG_CELLS[opponent]
    moves: dict[int, float] = {}

    def add(delta: tuple[int, int], probability: float) -> None:
        target = _step(opponent, delta, index)
        moves[target] = moves.get(target, 0.0) + probability

    if col == robot_col:
        add((0, 1), 0.2)
        add((0, -1), 0.2)
    else:
        add((0, 1) if col > robot_col else (0, -1), 0.4)
    if row == robot_row:
        add((-1, 0), 0.2)
        add((1, 0), 0.2)
    else:
        add((1, 0) if row > robot_row else (-1, 0), 0.4)
    add((0, 0), 0.2)
    return moves


def tag(discount: float = 0.95) -> TabularPOMDP:
    """The Tag POMDP: a robot chases an opponent that moves away from it.

    State ``robot * 29 + opponent`` over :data:`TAG_CELLS`, plus state 841, the single
    absorbing state reached by a successful tag. The robot moves deterministically (a move
    into a wall stays); every move costs 1; ``tag`` costs 10 unless robot and opponent share
    a cell, which gives +10 and ends the episode. The opponent, from the robot's position
    before the move and per axis, moves away with probability 0.4 (0.2 each way when on the
    robot's row or column) and stays with 0.2; moves into walls stay. Observations 0..28 are
    the robot's cell, 29 means "same cell as the opponent". The initial belief is uniform over
    the 841 (robot, opponent) pairs.

    Args:
        discount: γ. Defaults to 0.95.

    Examples:
        >>> pomdp = tag()
        >>> pomdp.num_states, pomdp.num_actions, pomdp.num_observations
        (842, 5, 30)
    """
    index = {cell: i for i, cell in enumerate(TAG_CELLS)}
    cells = len(TAG_CELLS)
    terminal_state = cells * cells
    num_states, num_actions, same_cell = terminal_state + 1, len(TAG_ACTIONS), cells
    transition = np.zeros((num_actions, num_states, num_states))
    reward = np.zeros((num_states, num_actions))
    for robot in range(cells):
        for opponent in range(cells):
            state = robot * cells + opponent
            moves = _opponent_moves(robot, opponent, index)
            for action in range(num_actions):
                if action == 4 and robot == opponent:
                    transition[action, state, terminal_state] = 1.0
                    reward[state, action] = _TAG_HIT
                    continue
                next_robot = robot if action == 4 else _step(robot, _MOVES[action], index)
                reward[state, action] = _TAG_MISS if action == 4 else _MOVE_REWARD
                for next_opponent, probability in moves.items():
                    transition[action, state, next_robot * cells + next_opponent] += probability
    transition[:, terminal_state, terminal_state] = 1.0

    observation = np.zeros((num_actions, num_states, cells + 1))
    for robot in range(cells):
        for opponent in range(cells):
            observation[:, robot * cells + opponent, same_cell if robot == opponent else robot] = 1.0
    observation[:, terminal_state, same_cell] = 1.0

    initial_belief = np.full(num_states, 1.0 / (cells * cells))
    initial_belief[terminal_state] = 0.0
    terminal = np.zeros(num_states, dtype=bool)
    terminal[terminal_state] = True
    return TabularPOMDP(transition, observation, reward, discount, initial_belief, terminal)
