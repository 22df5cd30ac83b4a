"""What a Hydra tool adds to its run folder once its checks pass (:func:`run_outputs`): the composed config as
Hydra would write it (``.hydra/config.yaml``, ``hydra.yaml``, ``overrides.yaml``) and the log file
``<output_dir>/<tool>.log``.

Hydra itself writes neither (``conf/hydra/default.yaml``: ``output_subdir: null``, the ``console`` job
logging), so a run refused by a check (a bad resume, a busy folder, a run too large) writes nothing at all,
and two runs into one folder never mix their files: ``neural-ras-ras`` writes the config with its other
outputs as one unit (:mod:`neural_ras.run_folder`), the other tools once their checks pass. The records
logged before the log file opens are kept and written first.
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from neural_ras.workflows.common import RunOutputs

LOG_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"
"""The log file's format (Hydra's default job logging's)."""
MAX_KEPT = 10_000
"""Records kept before the log file opens (the oldest are dropped beyond)."""


class DeferredLog(logging.Handler):
    """A root handler that keeps the records logged before :meth:`open` and hands them, and every later one,
    to the file handler it opens."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []
        self.target: logging.Handler | None = None

    def emit(self, record: logging.LogRecord) -> None:
        if self.target is not None:
            self.target.handle(record)
        elif len(self.records) < MAX_KEPT:
            self.records.append(record)

    def open(self, path: Path) -> None:
        """Open the log file ``path`` (appended to), write the kept records and forward the later ones."""
        if self.target is not None:
            return
        handler = logging.FileHandler(path)
        handler.setFormatter(logging.Formatter(LOG_FORMAT))
        for record in self.records:
            handler.handle(record)
        self.records.clear()
        self.target = handler

    def close(self) -> None:
        if self.target is not None:
            self.target.close()
        super().close()


def hydra_files(cfg: DictConfig) -> tuple[dict[str, str], str]:
    """``(files, job name)``: Hydra's three config files of this job, as its ``output_subdir`` would hold them,
    and the job's name (``grid``, ``ras``, ``train``: the log file's); no files outside a Hydra job."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}, "run"
    hydra_cfg = HydraConfig.get()
    files = {
        ".hydra/config.yaml": OmegaConf.to_yaml(cfg),
        ".hydra/hydra.yaml": OmegaConf.to_yaml(OmegaConf.create({"hydra": OmegaConf.to_container(hydra_cfg)})),
        ".hydra/overrides.yaml": OmegaConf.to_yaml(hydra_cfg.overrides.task),
    }
    return files, str(hydra_cfg.job.name)


def run_outputs(cfg: DictConfig) -> RunOutputs:
    """The :class:`~neural_ras.workflows.common.RunOutputs` of this Hydra job: its config files, and a log file
    opened in the run folder when the run starts (the records before it kept, :class:`DeferredLog`)."""
    files, name = hydra_files(cfg)
    deferred = DeferredLog()
    logging.getLogger().addHandler(deferred)
    return RunOutputs(files=files, on_start=lambda folder: deferred.open(Path(folder) / f"{name}.log"))
