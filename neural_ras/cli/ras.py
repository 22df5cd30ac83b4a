"""``neural-ras-ras``: Algorithm 1 on a problem's candidates; writes the RAS set, a report and a figure.

    neural-ras-ras problem=paper_di1
    neural-ras-ras problem=paper_dubins_pi ras.sampling=value_optimal
    neural-ras-ras problem=paper_di3 robustness.seeds=5
    neural-ras-ras problem=paper_di1 source=neural runs=runs/paper_di1   # networks, certified by the grid

See :mod:`neural_ras.workflows.ras` for what it reads and writes.
"""

from __future__ import annotations

import hydra
import matplotlib
from omegaconf import DictConfig

from neural_ras.cli.errors import hydra_task, run_hydra_tool
from neural_ras.configs import config_dir


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="ras")
@hydra_task
def _task(cfg: DictConfig) -> None:
    matplotlib.use("Agg")
    from neural_ras.cli.outputs import run_outputs
    from neural_ras.cli.runtime import build_runtime
    from neural_ras.workflows.common import work_size
    from neural_ras.workflows.ras import run_ras

    run_ras(cfg, build_runtime(cfg.runtime, work_size(cfg)), run_outputs(cfg))


def main() -> None:
    """Console entry point: exit code 0 on success, 1 when ``ras.mode=sound`` proves no candidate (the reason on
    stderr; the run is written), 2 on bad input (one line on stderr), 3 on an internal error
    (:mod:`neural_ras.cli.errors`)."""
    from neural_ras.workflows.ras_sound import NothingProvenError

    run_hydra_tool("neural-ras-ras", _task, failures=(NothingProvenError,))


if __name__ == "__main__":
    main()
