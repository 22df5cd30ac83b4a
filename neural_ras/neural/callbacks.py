"""Training callbacks: the divergence guard that stops a run whose loss turns non-finite or explodes."""

from __future__ import annotations

import math
from collections.abc import Mapping

from lightning.pytorch.callbacks import Callback


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf or grew past ``max_ratio`` times its best value."""


class DivergenceGuard(Callback):
    """Stops training with :class:`TrainingDiverged` on a non-finite or diverging loss.

    The exception leaves the checkpoints untouched, so ``last.ckpt`` is the last good state.

    Args:
        max_ratio: a loss above ``max_ratio * best loss so far`` (after warm-up) counts as diverged.
        warmup_steps: steps before the ratio test starts (non-finite losses stop at once).
    """

    def __init__(self, max_ratio: float = 1e4, warmup_steps: int = 50) -> None:
        if not max_ratio > 1:
            raise ValueError(f"max_ratio must be > 1, got {max_ratio}")
        self.max_ratio = float(max_ratio)
        self.warmup_steps = int(warmup_steps)
        self.best = math.inf

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = float(outputs["loss"] if isinstance(outputs, Mapping) else outputs)
        step = trainer.global_step
        where = f"at step {step}; the run stopped and kept its last good checkpoint in {trainer.default_root_dir}"
        if not math.isfinite(loss):
            raise TrainingDiverged(f"loss is {loss} {where} (lower optim.lr or check the problem)")
        if step > self.warmup_steps and loss > self.max_ratio * self.best:
            raise TrainingDiverged(f"loss {loss:.3g} exceeds {self.max_ratio:g} x its best {self.best:.3g} {where}")
        if step >= self.warmup_steps:
            self.best = min(self.best, loss)

    def state_dict(self) -> dict[str, float]:
        return {"best": self.best}

    def load_state_dict(self, state_dict: dict[str, float]) -> None:
        self.best = float(state_dict["best"])
