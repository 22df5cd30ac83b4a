"""Where and when the collocation points go (band at the curriculum's leading time, the residual-paced
curriculum), the residual weighting of the loss and the learning-rate schedule."""

from __future__ import annotations

import math

import pytest
import torch
from train_configs import cart_config

from neural_ras.neural.collocation import CollocationSampler
from neural_ras.neural.losses import residual_penalty, upper_bound_hinge
from neural_ras.neural.module import ValueFunctionModule, lr_factor
from neural_ras.neural.sampler_options import SamplerOptions

pytestmark = pytest.mark.usefixtures("one_thread")

BASE = {"batch_size": 200, "curriculum_steps": 100, "seed": 5}
CART = cart_config("cart_curriculum", 41)


def _sampler(**options) -> CollocationSampler:
    """A sampler on the box [-2, 2] x [-1, 1] with horizon 2 and the options ``BASE`` updated by ``options``."""
    return CollocationSampler([-2.0, -1.0], [2.0, 1.0], 2.0, SamplerOptions(**{**BASE, **options}), band_level=0.0)


def test_leading_band_candidates_lie_in_the_curriculum_slab_and_leave_the_batch_alone():
    uniform = _sampler(band_fraction=0.5)
    leading = _sampler(band_fraction=0.5, band_tau="leading", band_tau_width=0.25)
    step = 59  # tau_max = 1.2
    _, tau = leading.band_candidates(step)
    assert float(tau.min()) >= 1.2 - 0.5 - 1e-6 and float(tau.max()) <= 1.2 + 1e-6
    assert float(tau.max() - tau.min()) > 0.45  # spread over the whole slab
    _, tau_uniform = uniform.band_candidates(step)
    assert float(tau_uniform.min()) < 0.1  # the uniform candidates reach down to tau = 0
    assert all(torch.equal(a, b) for a, b in zip(leading.sample(step), uniform.sample(step)))
    _, early = leading.band_candidates(9)  # tau_max = 0.2 < the slab width: the slab is [0, 0.2]
    assert float(early.min()) >= 0.0 and float(early.max()) <= 0.2 + 1e-6


def test_paced_tau_max_stops_at_the_first_slab_above_tolerance_and_never_below_linear():
    s = _sampler(curriculum="residual", pace_levels=4, pace_points=8, pace_tolerance=0.1)
    assert s.paced_tau_max(10, torch.tensor([0.5, 0.01, 0.01, 0.01])) == pytest.approx(0.5)  # first slab fails
    assert s.paced_tau_max(10, torch.tensor([0.05, 0.2, 0.01, 0.01])) == pytest.approx(1.0)  # the slab beyond
    assert s.paced_tau_max(10, torch.tensor([0.05, 0.05, 0.05, 0.05])) == pytest.approx(2.0)  # all learnt
    assert s.paced_tau_max(79, torch.tensor([0.5, 0.5, 0.5, 0.5])) == pytest.approx(s.tau_max(79))  # linear floor


def test_pace_probe_is_stateless_rank_free_and_covers_every_slab():
    s = _sampler(curriculum="residual", pace_levels=4, pace_points=50)
    states, tau = s.pace_probe(7)
    again = s.pace_probe(7)
    assert torch.equal(states, again[0]) and torch.equal(tau, again[1])
    assert not torch.equal(tau, s.pace_probe(8)[1])
    slabs = tau.reshape(4, 50)
    for j in range(4):
        assert float(slabs[j].min()) >= 0.5 * j and float(slabs[j].max()) <= 0.5 * (j + 1)
    assert (states[:, 0].abs() <= 2).all() and (states[:, 1].abs() <= 1).all()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"band_tau": "late"}, r"sampler.band_tau must be one of \['uniform', 'leading'\]"),
    ({"band_tau_width": 0.0}, "sampler.band_tau_width must be a finite number > 0"),
    ({"curriculum": "adaptive"}, r"sampler.curriculum must be one of \['linear', 'residual'\]"),
    ({"pace_levels": 0}, "sampler.pace_levels must be an integer >= 1"),
    ({"pace_tolerance": 0.0}, "sampler.pace_tolerance must be a finite number > 0"),
])
def test_time_options_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SamplerOptions(**BASE, **kwargs)


def test_module_paces_its_curriculum_by_its_own_residual():
    sampler = {"batch_size": 64, "curriculum_steps": 1000, "curriculum": "residual", "pace_levels": 4,
               "pace_points": 16, "pace_tolerance": 1e3}
    loose = ValueFunctionModule(problem=CART, value="reach_1", model={"width": 8, "depth": 1}, sampler=sampler)
    assert loose.curriculum_tau_max(3) == pytest.approx(1.0)  # every slab passes a huge tolerance
    strict = ValueFunctionModule(problem=CART, value="reach_1", model={"width": 8, "depth": 1},
                                 sampler={**sampler, "pace_tolerance": 1e-6})
    assert strict.curriculum_tau_max(3) == pytest.approx(0.25)  # the first slab fails; the linear floor is 0.004
    assert strict.curriculum_tau_max(899) == pytest.approx(0.9)  # the linear schedule is the deadline
    _, tau = strict.collocation_points(3)
    assert float(tau.max()) <= 0.25 and strict.last_tau_max == pytest.approx(0.25)


def test_residual_penalty_weights_the_large_residuals():
    res = torch.tensor([0.1, -0.1, 0.1, 2.0], dtype=torch.float64)
    assert float(residual_penalty(res, "l2")) == pytest.approx(float(res.square().mean()))
    assert float(residual_penalty(res, "l1")) == pytest.approx(float(res.abs().mean()))
    weighted = residual_penalty(res, "l2", power=1.0)
    w = res.abs() / res.abs().mean()
    assert float(weighted) == pytest.approx(float((w * res.square()).mean()))
    assert float(weighted) > float(residual_penalty(res, "l2"))  # the 2.0 dominates more
    x = res.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(residual_penalty(x, "l2", power=1.0), x)
    assert torch.allclose(grad, 2 * w * res / 4)  # the weights are constants


def test_upper_bound_hinge_is_one_sided():
    values = torch.tensor([0.0, 1.0, -1.0])
    bounds = torch.tensor([0.5, 0.5, -2.0])
    assert float(upper_bound_hinge(values, bounds, "l1")) == pytest.approx((0.5 + 1.0) / 3)
    assert float(upper_bound_hinge(values, bounds, "l2")) == pytest.approx((0.25 + 1.0) / 3)
    assert float(upper_bound_hinge(bounds - 1.0, bounds)) == 0.0


def test_lr_factor_warms_up_then_decays_to_the_final_rate():
    kw = {"lr": 1e-3, "lr_final": 1e-5, "total": 1000}
    assert lr_factor(0, **kw, warmup=100) == pytest.approx(0.01)
    assert lr_factor(99, **kw, warmup=100) == pytest.approx(1.0)
    assert lr_factor(100, **kw, warmup=100) == pytest.approx(1.0)
    assert lr_factor(550, **kw, warmup=100) == pytest.approx((1e-5 + 0.5 * (1e-3 - 1e-5)) / 1e-3)
    assert lr_factor(1000, **kw, warmup=100) == pytest.approx(0.01)
    assert lr_factor(0, **kw) == pytest.approx(1.0) and lr_factor(5000, **kw) == pytest.approx(0.01)
    assert lr_factor(250, **kw) == pytest.approx((1e-5 + 0.5 * (1e-3 - 1e-5) * (1 + math.cos(math.pi / 4))) / 1e-3)
    assert lr_factor(7, lr=1e-3, lr_final=1e-5, total=0) == 1.0


def test_band_level_must_be_a_number():
    with pytest.raises(ValueError, match=r"sampler.band_level must be 'auto' or a finite number"):
        SamplerOptions(**BASE, band_level="im")


@pytest.mark.parametrize(("problem_name", "offset", "expected"), [
    ("paper_di3", 0.2686, 0.5 - 0.2686),  # the disc of radius 0.5 about (0, 1): nearest the POI at (0, 0.5)
    ("paper_dubins_pi", 1.2, math.hypot(0.5, 1.5) - 1.2),  # the box corner (3, 2), 1.58 from the POI
])
def test_rclvf_band_level_auto_is_the_smallest_h_over_the_forever_obstacle(problem_name, offset, expected):
    from omegaconf import OmegaConf

    from neural_ras.configs import config_dir

    problem = OmegaConf.to_container(OmegaConf.load(config_dir() / "problem" / f"{problem_name}.yaml"))
    module = ValueFunctionModule(problem=problem, value="rclvf", model={"width": 8, "depth": 1},
                                 value_settings={"horizon": 5.0, "rclvf_offset": offset},
                                 sampler={"batch_size": 64, "band_fraction": 0.25})
    assert module.sampler.band_level == pytest.approx(expected, abs=1e-9)
    reach = ValueFunctionModule(problem=problem, value="reach_1", model={"width": 8, "depth": 1},
                                sampler={"batch_size": 64, "band_fraction": 0.25})
    assert reach.sampler.band_level == 0.0
