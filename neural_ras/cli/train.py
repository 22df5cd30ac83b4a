"""``neural-ras-train``: train SIREN value functions on HJI-VI residuals (Lightning + Hydra).

    neural-ras-train problem=paper_di1 value=reach_1
    neural-ras-train experiment=paper_di1_reach_1
    neural-ras-train problem=paper_di1 value=all               # every value Algorithm 1 needs
    neural-ras-train ... ckpt_path=<run>/checkpoints/last.ckpt  # resume exactly where it stopped
    neural-ras-train ... trainer=ddp trainer.devices=4          # each rank samples its own points

See :mod:`neural_ras.workflows.train` for the run folder it writes. Exit code 1 when training diverged.
"""

from __future__ import annotations

import logging

import hydra
import matplotlib
from omegaconf import DictConfig

from neural_ras.configs import config_dir

log = logging.getLogger("neural_ras.train")


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> None:
    """Console entry point."""
    matplotlib.use("Agg")
    from neural_ras.neural.callbacks import TrainingDiverged
    from neural_ras.workflows.train import train

    try:
        train(cfg)
    except TrainingDiverged as err:
        log.error("training diverged: %s", err)
        raise SystemExit(1) from err


if __name__ == "__main__":
    main()
