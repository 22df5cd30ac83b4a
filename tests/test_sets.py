"""Implicit sets: signs, exact signed distances, combinations, config parsing."""

from __future__ import annotations

import math

import pytest
import torch

from neural_ras.sets import Ball, Box, Complement, Intersection, Union, make_set


def test_ball_signed_distance_and_cylinder_dims() -> None:
    ball = Ball([0.0, 1.0], 0.5)
    x = torch.tensor([[0.0, 1.0], [0.0, 2.0], [3.0, 5.0]], dtype=torch.float64)
    torch.testing.assert_close(ball.signed_distance(x), torch.tensor([-0.5, 0.5, 4.5], dtype=torch.float64))
    torch.testing.assert_close(ball.target_function(x), -ball.obstacle_function(x))
    cyl = Ball([3.5, 3.5], 1.0, dims=[0, 1])
    x3 = torch.tensor([[3.5, 3.5, 2.0], [3.5, 5.5, -1.0]], dtype=torch.float64)
    torch.testing.assert_close(cyl.signed_distance(x3), torch.tensor([-1.0, 1.0], dtype=torch.float64))


def test_box_exact_signed_distance() -> None:
    box = Box([-1.0, -1.0], [3.0, 2.0])
    x = torch.tensor([[1.0, 0.5], [4.0, 0.0], [4.0, 3.0], [2.5, 0.0], [-1.0, 0.0]], dtype=torch.float64)
    expected = torch.tensor([-1.5, 1.0, math.sqrt(2.0), -0.5, 0.0], dtype=torch.float64)
    torch.testing.assert_close(box.signed_distance(x), expected)


def test_box_signed_distance_matches_brute_force_distance_to_boundary() -> None:
    box = Box([-1.0, -0.5], [1.0, 0.5])
    t = torch.linspace(0, 1, 4001, dtype=torch.float64)
    boundary = torch.cat(
        [
            torch.stack([-1 + 2 * t, torch.full_like(t, -0.5)], -1),
            torch.stack([-1 + 2 * t, torch.full_like(t, 0.5)], -1),
            torch.stack([torch.full_like(t, -1.0), -0.5 + t], -1),
            torch.stack([torch.full_like(t, 1.0), -0.5 + t], -1),
        ]
    )
    x = torch.rand(200, 2, dtype=torch.float64) * 4 - 2
    dist = torch.cdist(x, boundary).min(-1).values
    sign = torch.where(box.contains(x), -1.0, 1.0).to(torch.float64)
    torch.testing.assert_close(box.signed_distance(x), sign * dist, atol=1e-3, rtol=0)


def test_union_intersection_complement() -> None:
    a = Ball([0.0], 1.0)
    b = Ball([1.5], 1.0)
    x = torch.tensor([[-0.9], [0.75], [2.4], [5.0]], dtype=torch.float64)
    assert (a | b).contains(x).tolist() == [True, True, True, False]
    assert (a & b).contains(x).tolist() == [False, True, False, False]
    assert (~a).contains(x).tolist() == [False, False, True, True]
    assert isinstance(a | b, Union) and isinstance(a & b, Intersection) and isinstance(~a, Complement)


def test_make_set_builds_the_dubins_obstacle() -> None:
    obstacle = make_set(
        {
            "type": "union",
            "sets": [
                {"type": "cylinder", "center": [-2.0, -2.0], "radius": 1.0, "dims": [0, 1]},
                {"type": "box", "lo": [-1.0, -1.0], "hi": [3.0, 2.0], "dims": [0, 1]},
            ],
        }
    )
    x = torch.tensor([[-2.0, -2.0, 0.0], [1.0, 0.0, 3.0], [4.0, 4.0, 0.0]], dtype=torch.float64)
    assert (obstacle.obstacle_function(x) >= 0).tolist() == [True, True, False]
    assert obstacle.dims() == (0, 1)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"type": "ball", "center": [0.0], "radius": -1.0}, "radius must be a finite number > 0"),
        ({"type": "ball", "center": [0.0, 0.0], "radius": 1.0, "dims": [0]}, "do not match center"),
        ({"type": "box", "lo": [1.0], "hi": [0.0]}, "lo < hi"),
        ({"type": "ellipse"}, "unknown set type 'ellipse'"),
        ({"type": "ball", "centre": [0.0], "radius": 1.0}, "bad parameters"),
        ({"center": [0.0]}, "must be a mapping with a 'type'"),
    ],
)
def test_bad_set_specs_raise(spec: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_set(spec)
