"""The LightningModule that trains one value network on its HJI-VI residual.

Everything needed to rebuild the network is a constructor argument saved as hyperparameters
(problem config, value name, model, value settings, sampler, optimiser, loss, training-step,
supervision and warm-start options), so a checkpoint alone reloads it. The grid reference for
validation and the coarse grid value of a warm start are *not* saved (they are data, passed at
construction by the training workflow).

Each training step draws its collocation points from
:class:`neural_ras.neural.collocation.CollocationSampler` keyed on ``(seed, global_rank, global_step)``:
the data loader only yields step tokens and holds no state, so resuming is exact and DDP ranks
draw different points. The optional band share of a batch (``sampler.band_fraction``) is chosen
from the sampler's candidates by the current network (:meth:`ValueFunctionModule.collocation_points`),
so it is a pure function of the step key and the parameters, both restored on resume; so are the
residual-paced curriculum (:meth:`ValueFunctionModule.curriculum_tau_max`), the rollout bounds of
``supervision=rollouts`` (from the current network) and the warm-start batches of ``init=coarse_grid``.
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

from neural_ras.configs import section
from neural_ras.dynamics import resolved_control_reserve, with_control_reserve
from neural_ras.metrics import GridReference, compare_on_reference
from neural_ras.neural.collocation import CollocationSampler, select_band
from neural_ras.neural.derivatives import terminal_with_gradient, value_with_input_derivatives
from neural_ras.neural.losses import residual_penalty, upper_bound_hinge
from neural_ras.neural.options import (
    InitOptions,
    LossOptions,
    ModelOptions,
    OptimOptions,
    StepOptions,
    SupervisionOptions,
    ValueSettings,
)
from neural_ras.neural.residuals import ValueSpec, hji_residual, level_of_interest, make_chained_terminal, value_spec
from neural_ras.neural.rollouts import disturbance_drift_rate, reach_upper_bounds
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.neural.siren import InputEncoding, Siren, ValueNetwork
from neural_ras.neural.terminals import ChainedTerminal
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.neural.warm_start import warm_start_batch
from neural_ras.problem import Problem
from neural_ras.value import ValueFunction


class _StepTokens(IterableDataset):
    """An endless stream of ``0``s: a training step needs no data from the loader."""

    def __iter__(self) -> Iterator[int]:
        while True:
            yield 0


def build_network(
    problem: Problem,
    spec: ValueSpec,
    model: ModelOptions | Mapping[str, Any] | None,
    boundary: str,
    one_sided: bool = False,
) -> ValueNetwork:
    """The :class:`ValueNetwork` of ``spec`` on ``problem``'s domain from its :class:`ModelOptions` (or a
    ``model`` mapping); ``one_sided`` bounds it by its terminal function by construction (``V <= r`` for a
    reach tube, ``V >= l`` otherwise)."""
    if not isinstance(model, ModelOptions):
        model = section(ModelOptions, "model", model)
    encoding = InputEncoding(problem.grid.lo, problem.grid.hi, problem.grid.periodic_dims, spec.horizon)
    first = None if model.first_omega_0 is None else float(model.first_omega_0)
    siren = Siren(encoding.num_features, width=model.width, depth=model.depth, omega_0=float(model.omega_0),
                  first_omega_0=first)
    if one_sided and spec.at_deadline:
        raise ValueError(f"value_settings.one_sided: {spec.name} holds its target at the deadline, which bounds "
                         "it neither above nor below by its terminal function")
    side = (-1 if spec.kind in ("reach", "reach_avoid") else 1) if one_sided else 0
    return ValueNetwork(encoding, siren, spec.terminal, float(model.output_scale), boundary, side)


class ValueFunctionModule(L.LightningModule):
    """Trains ``V(x, tau)`` for value ``value`` of the problem described by ``problem``.

    Every section is a plain mapping (so the checkpoint's hyperparameters load with ``weights_only=True``),
    built into its settings object here, whose defaults fill what it leaves out.

    Args:
        problem: a problem config mapping (``conf/problem/*.yaml`` shape).
        value: one of the problem's ``value_names()``.
        model: :class:`~neural_ras.neural.options.ModelOptions` (the SIREN).
        value_settings: :class:`~neural_ras.neural.options.ValueSettings` (horizon, R-CLVF offset and cap,
            boundary, one-sidedness; robust mode's ``chained_to``, ``chain_margin_cells`` (records) and
            ``control_reserve``: trained for ``1 - control_reserve`` of the control box, as the grid
            solver's chained values are).
        sampler: :class:`~neural_ras.neural.sampler_options.SamplerOptions` (the :class:`CollocationSampler`'s
            settings; ``band_level=auto``: :func:`~neural_ras.neural.residuals.level_of_interest`).
        optim: :class:`~neural_ras.neural.options.OptimOptions` (Adam, warm-up, cosine decay: :func:`lr_factor`).
        loss: :class:`~neural_ras.neural.options.LossOptions` (``norm``, ``terminal_weight``,
            ``residual_power``).
        train_step: :class:`~neural_ras.neural.options.StepOptions` (``derivatives``, ``compile``).
        supervision: :class:`~neural_ras.neural.options.SupervisionOptions` (rollout upper bounds of a
            reach tube).
        init: :class:`~neural_ras.neural.options.InitOptions` (a warm start from a coarse grid value).
        reference: grid reference for validation metrics (not saved in the checkpoint).
        warm_start: the coarse grid value of ``init=coarse_grid`` (data, not saved: the training
            workflow solves it again on resume).
        target_field: a robust value's target field on the problem grid and ``l*`` (``finish``), from
            :func:`neural_ras.chaining.target_field` (saved in the checkpoint's weights; None when a
            checkpoint is about to be loaded).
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
        supervision: Mapping[str, Any] | None = None,
        init: Mapping[str, Any] | None = None,
        reference: GridReference | None = None,
        warm_start: ValueFunction | None = None,
        target_field: tuple[Tensor, float | None] | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["reference", "warm_start", "target_field"])
        settings = section(ValueSettings, "value_settings", value_settings)
        self.model_options = section(ModelOptions, "model", model)
        self.optim_options = section(OptimOptions, "optim", optim)
        self.problem = Problem.from_config(problem)
        self.spec = value_spec(
            self.problem,
            value,
            horizon=settings.horizon,
            rclvf_offset=settings.rclvf_offset,
            divergence_cap=settings.divergence_cap,
            chained=self._terminal_for(value, target_field),
        )
        self.dynamics = self.problem.dynamics
        if self.spec.chained is not None:
            reserve = resolved_control_reserve(self.dynamics, settings.control_reserve)
            self.dynamics = with_control_reserve(self.dynamics, reserve)
        self.net = build_network(self.problem, self.spec, self.model_options, settings.boundary, settings.one_sided)
        self.sampler = self._sampler(section(SamplerOptions, "sampler", sampler))
        if settings.boundary == "exact" and self.sampler.options.pretrain_steps > 0:
            raise ValueError(
                "sampler.pretrain_steps > 0 fits the terminal condition: it needs value_settings.boundary=soft"
            )
        self.loss_options = section(LossOptions, "loss", loss)
        self.step_options = section(StepOptions, "train_step", train_step)
        self.supervision = section(SupervisionOptions, "supervision", supervision)
        self.init_options = section(InitOptions, "init", init)
        if self.init_options.kind != "none" and self.spec.chained is not None:
            raise ValueError(f"init={self.init_options.kind} solves a coarse grid value, which {value} (a chained "
                             "value, its target another value function) has none of; use init=none")
        self.drift_rate = self._check_supervision()
        self.reference = reference
        self.warm_start = warm_start
        self.last_tau_max = 0.0
        self.last_terms: dict[str, Tensor] = {}
        self._residual_fn = None

    def _sampler(self, options: SamplerOptions) -> CollocationSampler:
        """The collocation sampler of ``options`` on the problem's domain and the value's horizon
        (``band_level=auto``: :func:`~neural_ras.neural.residuals.level_of_interest`)."""
        level = level_of_interest(self.problem, self.spec) if options.band_level == "auto" else options.band_level
        return CollocationSampler(self.problem.grid.lo, self.problem.grid.hi, self.spec.horizon, options, level)

    def _terminal_for(self, value: str, target_field: tuple[Tensor, float | None] | None) -> ChainedTerminal | None:
        """A robust value's terminal (None for the paper's values, which take no target field)."""
        if not self.problem.check_value_name(value).chained:
            if target_field is not None:
                raise ValueError(f"{value} is not a chained value: it takes no target_field")
            return None
        field, level = (None, None) if target_field is None else target_field
        return make_chained_terminal(self.problem, value, field, level)

    def _check_supervision(self) -> float:
        """The disturbance drift rate of rollout bounds (0 without supervision); ValueError where they do not apply."""
        if self.supervision.kind == "none":
            return 0.0
        if self.spec.kind != "reach" or self.spec.chained is not None:
            raise ValueError(
                f"supervision=rollouts bounds reach tubes only; {self.spec.name} is a {self.spec.kind} value"
            )
        lo = torch.tensor(self.problem.grid.lo, dtype=torch.float64)
        hi = torch.tensor(self.problem.grid.hi, dtype=torch.float64)
        return disturbance_drift_rate(self.dynamics, lo, hi)

    def value_function(self) -> NeuralValueFunction:
        """The network as a :class:`NeuralValueFunction` (shares the parameters)."""
        return NeuralValueFunction(self.net, self.spec)

    def _penalty(self, res: Tensor) -> Tensor:
        return residual_penalty(res, self.loss_options.norm)

    def curriculum_tau_max(self, step: int) -> float:
        """The curriculum's ``tau_max`` at ``step``: the sampler's linear schedule, or with
        ``sampler.curriculum=residual`` the one paced by the current network's residual on the sampler's
        probe points (closed-form derivatives, no parameter gradients; the same on every rank)."""
        if self.sampler.options.curriculum == "linear" or self.sampler.pretraining(step):
            return self.sampler.tau_max(step)
        states, tau = self.sampler.pace_probe(step, device=self.device, dtype=self.dtype)
        terminal = terminal_with_gradient(self.spec.terminal, states)
        with torch.no_grad():
            derivatives = value_with_input_derivatives(self.net, states, tau, *terminal, "reverse")
            res = hji_residual(self.spec, self.dynamics, states, *derivatives)
        slab_rms = res.reshape(self.sampler.options.pace_levels, -1).square().mean(-1).sqrt()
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
        mode = self.step_options.derivatives
        derivatives = value_with_input_derivatives(self.net, states, tau, terminal, terminal_grad, mode)
        return hji_residual(self.spec, self.dynamics, states, *derivatives)

    def residuals(self, states: Tensor, tau: Tensor) -> Tensor:
        """The HJI-VI residual ``(N,)`` at ``states (N, n)``, ``tau (N,)``, differentiable in the parameters
        (its closed form compiled on first use with ``train_step.compile``)."""
        if self.step_options.derivatives == "autograd":
            derivatives = self.net.with_gradients(states, tau, create_graph=True)
            return hji_residual(self.spec, self.dynamics, states, *derivatives)
        if self._residual_fn is None:
            fn = self._closed_form_residual
            self._residual_fn = torch.compile(fn, dynamic=False) if self.step_options.compile else fn
        return self._residual_fn(states, tau, *terminal_with_gradient(self.spec.terminal, states))

    def _warm_start_loss(self, step: int, rank: int) -> Tensor:
        if self.warm_start is None:
            raise ValueError(
                "init=coarse_grid trains on a coarse grid value: pass warm_start (the training workflow does)"
            )
        states, tau, targets = warm_start_batch(
            self.sampler, self.spec, self.warm_start, step, self.init_options.levels, rank
        )
        like = {"device": self.device, "dtype": self.dtype}
        states, tau, targets = states.to(**like), tau.to(**like), targets.to(**like)
        return self._penalty(self.net(states, tau) - targets)

    def _supervision_loss(self, step: int, rank: int) -> Tensor | None:
        """The hinge on rollout upper bounds at ``step`` (None when this step has none)."""
        if self.supervision.kind == "none" or step % self.supervision.every or self.last_tau_max <= 0:
            return None
        starts = self.sampler.states(step, rank, self.supervision.count, device=self.device, dtype=self.dtype)
        states, tau, bounds = reach_upper_bounds(
            self.net, self.dynamics, self.spec.terminal, starts, self.last_tau_max,
            dt=self.supervision.dt, drift_rate=self.drift_rate,
        )
        inside = self.problem.grid.contains(states)
        return upper_bound_hinge(self.net(states[inside], tau[inside]), bounds[inside], self.loss_options.norm)

    def loss_at(self, step: int, rank: int = 0) -> Tensor:
        """The training loss of ``step`` on ``rank``: the warm-start regression for the first ``init.steps``
        steps, else the (weighted) residual penalty, the soft boundary's terminal penalty and the rollout
        hinge. :attr:`last_terms` holds its parts."""
        if step < self.init_options.warm_steps:
            loss = self._warm_start_loss(step, rank)
            self.last_terms = {"warm_start": loss.detach()}
            return loss
        states, tau = self.collocation_points(step, rank)
        if self.sampler.pretraining(step):
            return self._penalty(self.net(states, tau) - self.spec.terminal(states))
        loss = residual_penalty(self.residuals(states, tau), self.loss_options.norm, self.loss_options.residual_power)
        self.last_terms = {"residual": loss.detach()}
        if self.net.boundary == "soft":
            zero = torch.zeros_like(tau)
            terminal = self._penalty(self.net(states, zero) - self.spec.terminal(states))
            loss = loss + self.loss_options.terminal_weight * terminal
        hinge = self._supervision_loss(step, rank)
        if hinge is not None:
            self.last_terms["supervision"] = hinge.detach()
            loss = loss + self.supervision.weight * hinge
        return loss

    def _logs_at(self, step: int) -> bool:
        """Whether ``step`` writes its training metrics: the trainer's logging steps and the last step
        (``self.log`` costs about as much as a small network's step; the loggers keep only these)."""
        trainer = self.trainer
        every = int(trainer.log_every_n_steps)
        return (every > 0 and (step + 1) % every == 0) or (trainer.max_steps > 0 and step + 1 >= trainer.max_steps)

    def training_step(self, batch: Any, batch_idx: int) -> Tensor:
        step = int(self.global_step)
        loss = self.loss_at(step, self.global_rank)
        if self._logs_at(step):
            self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=False, batch_size=1)
            self.log("train/tau_max", self.last_tau_max, on_step=True, on_epoch=False, batch_size=1)
            for name, term in self.last_terms.items():
                self.log(f"train/{name}", term, on_step=True, on_epoch=False, batch_size=1)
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
        optim = self.optim_options
        lr = float(optim.lr)
        opt = torch.optim.Adam(self.parameters(), lr=lr, weight_decay=float(optim.weight_decay), fused=True)
        total = int(self.trainer.max_steps) if self.trainer is not None and self.trainer.max_steps > 0 else 0
        schedule = functools.partial(lr_factor, lr=lr, lr_final=float(optim.lr_final), total=total,
                                     warmup=int(optim.warmup_steps))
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
