"""The LightningModule that trains one value network on its HJI-VI residual.

Everything needed to rebuild the network is a constructor argument saved as hyperparameters
(problem config, value name, model, value settings, sampler, optimiser, loss), so a checkpoint
alone reloads it. The grid reference for validation is *not* saved (it is data, passed at
construction by the training CLI).

Each training step draws its collocation points from
:class:`neural_ras.neural.sampling.CollocationSampler` keyed on ``(seed, global_rank, global_step)``:
the data loader only yields step tokens and holds no state, so resuming is exact and DDP ranks
draw different points. The optional band share of a batch (``sampler.band_fraction``) is chosen
from the sampler's candidates by the current network (:meth:`ValueFunctionModule.collocation_points`),
so it is a pure function of the step key and the parameters, both restored on resume.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Mapping
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, IterableDataset

from neural_ras.metrics import GridReference, compare_on_reference
from neural_ras.neural.derivatives import DERIVATIVE_MODES, terminal_with_gradient, value_with_input_derivatives
from neural_ras.neural.losses import NORMS, residual_penalty
from neural_ras.neural.residuals import ValueSpec, hji_residual, value_spec
from neural_ras.neural.sampling import CollocationSampler, select_band
from neural_ras.neural.siren import InputEncoding, Siren, ValueNetwork
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem

MODEL_KEYS = ("width", "depth", "omega_0", "first_omega_0", "output_scale")
VALUE_KEYS = ("horizon", "rclvf_offset", "divergence_cap", "boundary")
SAMPLER_KEYS = (
    "batch_size", "curriculum_steps", "pretrain_steps", "terminal_fraction", "seed",
    "focus_lo", "focus_hi", "focus_fraction", "band_fraction", "band_pool", "band_level", "band_tau",
    "band_tau_width", "curriculum", "pace_levels", "pace_points", "pace_tolerance",
)
OPTIM_KEYS = ("lr", "lr_final", "weight_decay", "warmup_steps")
LOSS_KEYS = ("norm", "terminal_weight", "residual_power")
STEP_KEYS = ("derivatives", "compile")


def _checked(section: str, cfg: Mapping[str, Any] | None, keys: tuple[str, ...]) -> dict[str, Any]:
    cfg = dict(cfg or {})
    unknown = sorted(set(cfg) - set(keys))
    if unknown:
        raise ValueError(f"{section} has unknown keys {unknown}; expected some of {list(keys)}")
    return cfg


class _StepTokens(IterableDataset):
    """An endless stream of ``0``s: a training step needs no data from the loader."""

    def __iter__(self) -> Iterator[int]:
        while True:
            yield 0


def build_network(problem: Problem, spec: ValueSpec, model: Mapping[str, Any], boundary: str) -> ValueNetwork:
    """The :class:`ValueNetwork` of ``spec`` on ``problem``'s domain from a model config."""
    model = _checked("model", model, MODEL_KEYS)
    encoding = InputEncoding(problem.grid.lo, problem.grid.hi, problem.grid.periodic_dims, spec.horizon)
    siren = Siren(
        encoding.num_features,
        width=model.get("width", 64),
        depth=model.get("depth", 3),
        omega_0=float(model.get("omega_0", 30.0)),
        first_omega_0=None if model.get("first_omega_0") is None else float(model["first_omega_0"]),
    )
    return ValueNetwork(encoding, siren, spec.terminal, float(model.get("output_scale", 1.0)), boundary)


class ValueFunctionModule(L.LightningModule):
    """Trains ``V(x, tau)`` for value ``value`` of the problem described by ``problem``.

    Args:
        problem: a problem config mapping (``conf/problem/*.yaml`` shape).
        value: one of the problem's ``value_names()``.
        model: ``width``, ``depth``, ``omega_0``, ``first_omega_0``, ``output_scale``.
        value_settings: ``horizon`` (stationary kinds), ``rclvf_offset``, ``divergence_cap``,
            ``boundary`` (``exact`` | ``soft``).
        sampler: :class:`CollocationSampler` settings (``batch_size``, ``curriculum_steps``,
            ``pretrain_steps``, ``terminal_fraction``, ``seed``, ``focus_lo``, ``focus_hi``,
            ``focus_fraction``, ``band_fraction``, ``band_pool``, ``band_level``, ``band_tau``,
            ``band_tau_width``, ``curriculum``, ``pace_levels``, ``pace_points``, ``pace_tolerance``).
        optim: Adam ``lr``, an optional linear warm-up over ``warmup_steps``, then cosine decay to
            ``lr_final`` at ``trainer.max_steps`` (:func:`lr_factor`), ``weight_decay``.
        loss: ``norm`` (``l2`` mean square or ``l1`` mean absolute residual), ``terminal_weight``
            (soft boundary only), ``residual_power`` (weights ``(|r| / mean |r|)^power`` toward the
            large residuals, :func:`~neural_ras.neural.losses.residual_penalty`; 0: none).
        train_step: ``derivatives`` (how the residual gets ``dV/dx``, ``dV/dtau``: ``reverse``, the
            closed-form vector-Jacobian chain, default; ``forward``; ``autograd``, the double-backward
            reference; :mod:`neural_ras.neural.derivatives`) and ``compile`` (``torch.compile`` the
            residual with its derivatives at the first training step; not with ``autograd``).
        reference: grid reference for validation metrics (not saved in the checkpoint).
    """

    def __init__(
        self,
        problem: Mapping[str, Any],
        value: str,
        model: Mapping[str, Any] | None = None,
        value_settings: Mapping[str, Any] | None = None,
        sampler: Mapping[str, Any] | None = None,
        optim: Mapping[str, Any] | None = None,
        loss: Mapping[str, Any] | None = None,
        train_step: Mapping[str, Any] | None = None,
        reference: GridReference | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["reference"])
        settings = _checked("value_settings", value_settings, VALUE_KEYS)
        sampler_cfg = _checked("sampler", sampler, SAMPLER_KEYS)
        self.optim_cfg = _checked("optim", optim, OPTIM_KEYS)
        loss_cfg = _checked("loss", loss, LOSS_KEYS)
        self.problem = Problem.from_config(problem)
        self.spec = value_spec(
            self.problem,
            value,
            horizon=settings.get("horizon"),
            rclvf_offset=settings.get("rclvf_offset"),
            divergence_cap=settings.get("divergence_cap"),
        )
        boundary = settings.get("boundary", "exact")
        self.net = build_network(self.problem, self.spec, model or {}, boundary)
        self.sampler = CollocationSampler(
            self.problem.grid.lo, self.problem.grid.hi, self.spec.horizon, **sampler_cfg
        )
        if boundary == "exact" and self.sampler.pretrain_steps > 0:
            raise ValueError(
                "sampler.pretrain_steps > 0 fits the terminal condition: it needs value_settings.boundary=soft"
            )
        self.norm = loss_cfg.get("norm", "l2")
        if self.norm not in NORMS:
            raise ValueError(f"loss.norm must be 'l1' or 'l2', got {self.norm!r}")
        self.residual_power = float(loss_cfg.get("residual_power", 0.0))
        if not self.residual_power >= 0:
            raise ValueError(f"loss.residual_power must be >= 0, got {self.residual_power}")
        self.last_tau_max = 0.0
        self.terminal_weight = float(loss_cfg.get("terminal_weight", 1.0))
        step_cfg = _checked("train_step", train_step, STEP_KEYS)
        self.derivatives = str(step_cfg.get("derivatives", "reverse"))
        if self.derivatives not in DERIVATIVE_MODES:
            raise ValueError(
                f"train_step.derivatives must be one of {list(DERIVATIVE_MODES)}, got {self.derivatives!r}"
            )
        self.compile_step = bool(step_cfg.get("compile", False))
        if self.compile_step and self.derivatives == "autograd":
            raise ValueError("train_step.compile needs closed-form derivatives (reverse or forward), not autograd")
        self._residual_fn = None
        self.reference = reference

    def value_function(self) -> NeuralValueFunction:
        """The network as a :class:`NeuralValueFunction` (shares the parameters)."""
        return NeuralValueFunction(self.net, self.spec)

    def _penalty(self, res: Tensor) -> Tensor:
        return residual_penalty(res, self.norm)

    def curriculum_tau_max(self, step: int) -> float:
        """The curriculum's ``tau_max`` at ``step``: the sampler's linear schedule, or with
        ``sampler.curriculum=residual`` the one paced by the current network's residual on the sampler's
        probe points (closed-form derivatives, no parameter gradients; the same on every rank)."""
        if self.sampler.curriculum == "linear" or self.sampler.pretraining(step):
            return self.sampler.tau_max(step)
        states, tau = self.sampler.pace_probe(step, device=self.device, dtype=self.dtype)
        terminal = terminal_with_gradient(self.spec.terminal, states)
        with torch.no_grad():
            derivatives = value_with_input_derivatives(self.net, states, tau, *terminal, "reverse")
            res = hji_residual(self.spec, self.problem.dynamics, states, *derivatives)
        slab_rms = res.reshape(self.sampler.pace_levels, -1).square().mean(-1).sqrt()
        return self.sampler.paced_tau_max(step, slab_rms)

    def collocation_points(self, step: int, rank: int = 0) -> tuple[Tensor, Tensor]:
        """``(states (B, n), tau (B,))`` of ``step`` on ``rank``: the sampler's batch followed by its band
        share, the ``band_count`` candidates whose current ``V`` is closest to ``band_level``, both up to
        :meth:`curriculum_tau_max`."""
        tau_max = self.curriculum_tau_max(step)
        self.last_tau_max = tau_max
        points = {"device": self.device, "dtype": self.dtype, "tau_max": tau_max}
        states, tau = self.sampler.sample(step, rank, **points)
        if self.sampler.band_count == 0:
            return states, tau
        pool_x, pool_tau = self.sampler.band_candidates(step, rank, **points)
        with torch.no_grad():
            keep = select_band(self.net(pool_x, pool_tau), self.sampler.band_level, self.sampler.band_count)
        return torch.cat([states, pool_x[keep]]), torch.cat([tau, pool_tau[keep]])

    def _closed_form_residual(self, states: Tensor, tau: Tensor, terminal: Tensor, terminal_grad: Tensor) -> Tensor:
        derivatives = value_with_input_derivatives(self.net, states, tau, terminal, terminal_grad, self.derivatives)
        return hji_residual(self.spec, self.problem.dynamics, states, *derivatives)

    def residuals(self, states: Tensor, tau: Tensor) -> Tensor:
        """The HJI-VI residual ``(N,)`` at ``states (N, n)``, ``tau (N,)``, differentiable in the parameters
        (its closed form compiled on first use with ``train_step.compile``)."""
        if self.derivatives == "autograd":
            derivatives = self.net.with_gradients(states, tau, create_graph=True)
            return hji_residual(self.spec, self.problem.dynamics, states, *derivatives)
        if self._residual_fn is None:
            fn = self._closed_form_residual
            self._residual_fn = torch.compile(fn, dynamic=False) if self.compile_step else fn
        return self._residual_fn(states, tau, *terminal_with_gradient(self.spec.terminal, states))

    def loss_at(self, step: int, rank: int = 0) -> Tensor:
        """The training loss of ``step`` on ``rank`` (its collocation points, residual and penalties)."""
        states, tau = self.collocation_points(step, rank)
        if self.sampler.pretraining(step):
            return self._penalty(self.net(states, tau) - self.spec.terminal(states))
        loss = residual_penalty(self.residuals(states, tau), self.norm, self.residual_power)
        if self.net.boundary == "soft":
            zero = torch.zeros_like(tau)
            loss = loss + self.terminal_weight * self._penalty(self.net(states, zero) - self.spec.terminal(states))
        return loss

    def training_step(self, batch: Any, batch_idx: int) -> Tensor:
        step = int(self.global_step)
        loss = self.loss_at(step, self.global_rank)
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=False, batch_size=1)
        self.log("train/tau_max", self.last_tau_max, on_step=True, on_epoch=False, batch_size=1)
        return loss

    def validation_step(self, batch: Any, batch_idx: int) -> None:
        if self.reference is None:
            return
        report = compare_on_reference(self.value_function(), self.reference)
        for key, val in report.summary().items():
            self.log(f"val/{key}", float(val), prog_bar=key == "iou", sync_dist=True, batch_size=1)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(_StepTokens(), batch_size=None)

    def val_dataloader(self) -> DataLoader:
        return DataLoader([0], batch_size=None)

    def configure_optimizers(self) -> dict[str, Any]:
        lr = float(self.optim_cfg.get("lr", 1e-4))
        opt = torch.optim.Adam(
            self.parameters(), lr=lr, weight_decay=float(self.optim_cfg.get("weight_decay", 0.0)), fused=True
        )
        total = int(self.trainer.max_steps) if self.trainer is not None and self.trainer.max_steps > 0 else 0
        schedule = functools.partial(
            lr_factor, lr=lr, lr_final=float(self.optim_cfg.get("lr_final", lr)), total=total,
            warmup=int(self.optim_cfg.get("warmup_steps", 0)),
        )
        sched = torch.optim.lr_scheduler.LambdaLR(opt, schedule)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def lr_factor(step: int, *, lr: float, lr_final: float, total: int, warmup: int = 0) -> float:
    """The learning rate of ``step`` over ``lr``: a linear warm-up from ``lr / warmup`` to ``lr`` over the
    first ``warmup`` steps, then a cosine decay to ``lr_final`` at step ``total`` (constant without a total)."""
    if step < warmup:
        return (step + 1) / warmup
    if total <= warmup:
        return 1.0
    frac = min(step - warmup, total - warmup) / (total - warmup)
    return (lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * frac))) / lr
