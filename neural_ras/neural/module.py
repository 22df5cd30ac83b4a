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

import math
from collections.abc import Iterator, Mapping
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, IterableDataset

from neural_ras.metrics import GridReference, compare_on_reference
from neural_ras.neural.derivatives import DERIVATIVE_MODES, terminal_with_gradient, value_with_input_derivatives
from neural_ras.neural.residuals import ValueSpec, hji_residual, value_spec
from neural_ras.neural.sampling import CollocationSampler, select_band
from neural_ras.neural.siren import InputEncoding, Siren, ValueNetwork
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem

MODEL_KEYS = ("width", "depth", "omega_0", "first_omega_0", "output_scale")
VALUE_KEYS = ("horizon", "rclvf_offset", "divergence_cap", "boundary")
SAMPLER_KEYS = (
    "batch_size", "curriculum_steps", "pretrain_steps", "terminal_fraction", "seed",
    "focus_lo", "focus_hi", "focus_fraction", "band_fraction", "band_pool", "band_level",
)
OPTIM_KEYS = ("lr", "lr_final", "weight_decay")
LOSS_KEYS = ("norm", "terminal_weight")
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
            ``focus_fraction``, ``band_fraction``, ``band_pool``, ``band_level``).
        optim: Adam ``lr``, cosine decay to ``lr_final`` over ``trainer.max_steps``, ``weight_decay``.
        loss: ``norm`` (``l2`` mean square or ``l1`` mean absolute residual), ``terminal_weight``
            (soft boundary only).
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
        if self.norm not in ("l1", "l2"):
            raise ValueError(f"loss.norm must be 'l1' or 'l2', got {self.norm!r}")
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
        return res.abs().mean() if self.norm == "l1" else res.square().mean()

    def collocation_points(self, step: int, rank: int = 0) -> tuple[Tensor, Tensor]:
        """``(states (B, n), tau (B,))`` of ``step`` on ``rank``: the sampler's batch followed by its band
        share, the ``band_count`` candidates whose current ``V`` is closest to ``band_level``."""
        states, tau = self.sampler.sample(step, rank, device=self.device, dtype=self.dtype)
        if self.sampler.band_count == 0:
            return states, tau
        pool_x, pool_tau = self.sampler.band_candidates(step, rank, device=self.device, dtype=self.dtype)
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
        loss = self._penalty(self.residuals(states, tau))
        if self.net.boundary == "soft":
            zero = torch.zeros_like(tau)
            loss = loss + self.terminal_weight * self._penalty(self.net(states, zero) - self.spec.terminal(states))
        return loss

    def training_step(self, batch: Any, batch_idx: int) -> Tensor:
        step = int(self.global_step)
        loss = self.loss_at(step, self.global_rank)
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=False, batch_size=1)
        self.log("train/tau_max", self.sampler.tau_max(step), on_step=True, on_epoch=False, batch_size=1)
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
        lr_final = float(self.optim_cfg.get("lr_final", lr))
        opt = torch.optim.Adam(
            self.parameters(), lr=lr, weight_decay=float(self.optim_cfg.get("weight_decay", 0.0)), fused=True
        )
        total = int(self.trainer.max_steps) if self.trainer is not None and self.trainer.max_steps > 0 else 0

        def factor(step: int) -> float:
            if total <= 0:
                return 1.0
            frac = min(step, total) / total
            return (lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * frac))) / lr

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
