"""``neural-ras-train``: train SIREN value functions on HJI-VI residuals (Lightning + Hydra).

    neural-ras-train problem=paper_di1 value=reach_1
    neural-ras-train experiment=paper_di1_reach_1
    neural-ras-train problem=paper_di1 value=paper value_settings.horizon=20   # every value Algorithm 1 needs
    neural-ras-train ... ckpt_path=<run>/checkpoints/last.ckpt  # resume exactly where it stopped
    neural-ras-train ... trainer=ddp trainer.devices=4          # each rank samples its own points

    neural-ras-train ... --cfg job                              # the composed config, every default included

The config's schemas (:mod:`neural_ras.workflows.config_store`) are registered before Hydra composes it, and
a renamed key or value (``value=all``) is refused first. See :mod:`neural_ras.workflows.train` for the run
folder it writes. Exit codes: 0 trained, 1 training diverged, 2 bad input (one line on stderr naming the key
or file), 3 an internal error.
"""

from __future__ import annotations

import hydra
import matplotlib
from omegaconf import DictConfig

from neural_ras.cli.errors import hydra_task, run_hydra_tool
from neural_ras.configs import config_dir


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
@hydra_task
def _task(cfg: DictConfig) -> None:
    matplotlib.use("Agg")
    from neural_ras.cli.outputs import run_outputs
    from neural_ras.cli.runtime import build_runtime
    from neural_ras.workflows.train import train

    train(cfg, build_runtime(cfg.runtime, None), run_outputs(cfg))


def main() -> None:
    """Console entry point: exit code 0 on success, 1 when training diverged, 2 on bad input (one line on
    stderr), 3 on an internal error (:mod:`neural_ras.cli.errors`)."""
    from neural_ras.neural.callbacks import TrainingDiverged

    run_hydra_tool("neural-ras-train", _task, failures=(TrainingDiverged,))


if __name__ == "__main__":
    main()
