"""bench.lan_speed's work count: matrix-product FLOPs of a hand-computable update and the 2M-step floor."""

from __future__ import annotations

import pytest
import torch

from bench import lan_speed


def test_matrix_products_are_counted_forward_and_backward():
    layer = torch.nn.Linear(3, 4)
    x = torch.randn(5, 3, requires_grad=True)
    with lan_speed._MatmulFlops() as counter:
        layer(x).sum().backward()
    # forward 5x3 @ 3x4, backward: the input's gradient 5x4 @ 4x3 and the weight's 4x5 @ 5x3
    assert counter.flops == 3 * (2 * 5 * 3 * 4)
    with lan_speed._MatmulFlops() as counter:
        torch.bmm(torch.randn(2, 5, 3), torch.randn(2, 3, 4))
    assert counter.flops == 2 * 2 * 5 * 3 * 4


def test_the_run_floor_is_the_protocols_work_at_the_given_rate():
    # 1 GFLOP on 500 real steps: 2 MFLOP a step; 2M frames x 2 updates x 32 episodes of them at 10 GFLOP/s
    minutes = lan_speed.run_update_floor_minutes(1e9, 500, 10.0)
    assert minutes == pytest.approx(2_000_000 * 2 * 32 * 2e6 / 10e9 / 60)
