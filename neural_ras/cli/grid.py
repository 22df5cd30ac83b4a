"""``neural-ras-grid``: compute the grid value functions a problem's Algorithm 1 needs.

    neural-ras-grid problem=paper_di1
    neural-ras-grid problem=paper_dubins grid.shape=[51,51,31] solver.accuracy=high output_dir=/tmp/dubins
    neural-ras-grid problem=paper_dubins_pi values=[reach_2]    # only the named values
    neural-ras-grid problem=paper_di1 reach_avoid=true          # also the classic reach-avoid value

See :mod:`neural_ras.workflows.grid` for what it writes.
"""

from __future__ import annotations

import hydra
import matplotlib
from omegaconf import DictConfig

from neural_ras.cli.errors import hydra_task, run_hydra_tool
from neural_ras.configs import config_dir


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="grid")
@hydra_task
def _task(cfg: DictConfig) -> None:
    matplotlib.use("Agg")
    from neural_ras.cli.outputs import run_outputs
    from neural_ras.cli.runtime import build_runtime
    from neural_ras.workflows.common import work_size
    from neural_ras.workflows.grid import run_grid

    run_grid(cfg, build_runtime(cfg.runtime, work_size(cfg)), run_outputs(cfg))


def main() -> None:
    """Console entry point: exit code 0 on success, 2 on bad input (one line on stderr), 3 on an internal
    error (:mod:`neural_ras.cli.errors`)."""
    run_hydra_tool("neural-ras-grid", _task)


if __name__ == "__main__":
    main()
