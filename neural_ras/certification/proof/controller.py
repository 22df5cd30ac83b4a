"""The controller a sound run proved, rebuilt from its files (:class:`ProvenController`).

It is a table, not an ACS: at step ``k`` (forward time ``k delta``) the state's cell on the proof's grid
gives the candidate control held for ``delta``; from the first step start at or after the last deadline at
which the state lies in ``I_M = {V_gamma <= l}`` (the interpolant on the proof's ``I_M`` grid) it follows
``I_M``'s table for ever, a control per ``im_delta`` (``delta / substeps``). A closed loop asks a
:class:`ProvenLoop` (:meth:`ProvenController.start`) for the controls every ``im_delta`` seconds. A state
outside the proven set has no proven control, and asking for one is an error that names it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from neural_ras.certification.proof.cells import CellGrid, refined_nodes
from neural_ras.certification.proof.invariance import NOT_PROVEN
from neural_ras.certification.proof.run import PROOF_FILE
from neural_ras.controller_spec import RERUN, load_run_files
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.run_folder import read_manifest


class ProvenController:
    """A sound run's proven controller (module docstring).

    Args:
        problem: the problem.
        rclvf: its R-CLVF grid value (``I_M``'s membership).
        tables: ``proof.npz``'s arrays.
    """

    def __init__(self, problem: Problem, rclvf: GridValueFunction, tables: dict[str, np.ndarray]) -> None:
        self.problem = problem
        self.delta = float(tables["delta"])
        self.im_delta = float(tables["im_delta"])
        self.substeps = round(self.delta / self.im_delta)
        self.controls = torch.from_numpy(tables["controls"])
        self.tables = torch.from_numpy(tables["tables"])
        self.im_table = torch.from_numpy(tables["im_table"])
        if "im_levels" not in tables:
            raise ValueError("proof.npz holds no im_levels (I_M's level per cell): it was written before I_M had one; "
                             "run ras.mode=sound again")
        self.im_levels = torch.from_numpy(tables["im_levels"]).reshape(-1)
        refine, im_refine = int(tables["refine"]), int(tables["im_refine"])
        self.cells = CellGrid(problem.grid.refined(refine))
        self.im_cells = CellGrid(problem.grid.refined(im_refine))
        self._im_nodes = refined_nodes(problem.grid, rclvf.frame(0.0), im_refine)
        self.steps = int(self.tables.shape[0])
        self.finish_step = round(problem.reach_times[-1] / self.delta)

    @classmethod
    def from_ras_run(cls, output_dir: str | Path) -> ProvenController:
        """The controller a ``neural-ras-ras ras.mode=sound`` run in ``output_dir`` proved: its files checked
        (:func:`~neural_ras.controller_spec.load_run_files` and ``proof.npz``'s digest in the manifest)."""
        files = load_run_files(output_dir)
        if files.spec.mode != "sound":
            raise ValueError(f"{output_dir} holds a {files.spec.mode} run; its controller is "
                             "neural_ras.controller.ACSController.from_ras_run's")
        read_manifest(output_dir, (PROOF_FILE,), RERUN)
        problem, values, _, _ = files.spec.build(["rclvf"])  # the table acts; only I_M's membership reads a value
        with np.load(Path(output_dir) / PROOF_FILE, allow_pickle=False) as data:
            tables = {key: data[key] for key in data.files}
        return cls(problem, values["rclvf"], tables)

    def in_im(self, states: Tensor) -> Tensor:
        """``(N,)`` bool: the states ``(N, n)`` in ``I_M``: at most their cell's level, in a cell its table controls
        (a cell whose least corner lies above its level holds none, whatever the interpolant's rounding there)."""
        x = states.to(torch.float64)
        cell = self.im_cells.cell_of(x)
        controlled = self.im_table.reshape(-1)[cell.clamp(min=0)] != NOT_PROVEN
        level = self.im_levels[cell.clamp(min=0)]
        return (cell >= 0) & controlled & (self.im_cells.grid.interpolate(self._im_nodes, x) <= level)

    def codes(self, states: Tensor, step: int, handed: Tensor) -> Tensor:
        """``(N,)`` each state's candidate index at step ``step`` (``I_M``'s table where ``handed``), an error
        naming a state outside the proven set."""
        x = states.to(torch.float64)
        codes = torch.full((x.shape[0],), NOT_PROVEN, dtype=torch.int64)
        cell = self.im_cells.cell_of(x)
        im = handed & (cell >= 0)
        codes[im] = self.im_table.reshape(-1)[cell[im]].to(torch.int64)
        if step < self.steps:
            cell = self.cells.cell_of(x)
            own = ~handed & (cell >= 0)
            codes[own] = self.tables[step].reshape(-1)[cell[own]].to(torch.int64)
        bad = (codes == NOT_PROVEN).nonzero().squeeze(-1)
        if bad.numel():
            raise ValueError(f"{bad.numel()} of {x.shape[0]} states are outside the proven set at step {step} "
                             f"(e.g. {x[bad[0]].tolist()}{', in I_M' if bool(handed[bad[0]]) else ''}): the proof "
                             "gives them no control")
        return codes

    def start(self, states: Tensor) -> ProvenLoop:
        """A closed loop from ``states`` ``(N, n)`` at forward time 0."""
        return ProvenLoop(self, states.shape[0])


class ProvenLoop:
    """One closed loop of a :class:`ProvenController`: :meth:`control` is asked every ``im_delta`` seconds from
    forward time 0 on."""

    def __init__(self, controller: ProvenController, count: int) -> None:
        self.controller = controller
        self.calls = 0
        self.handed = torch.zeros(count, dtype=torch.bool)
        self.held = torch.zeros(count, dtype=torch.int64)

    def control(self, states: Tensor) -> Tensor:
        """``(N, m)``: the controls to hold for the next ``im_delta`` seconds at ``states`` ``(N, n)``."""
        ctrl = self.controller
        step, sub = divmod(self.calls, ctrl.substeps)
        self.calls += 1
        if sub == 0:
            if step >= ctrl.finish_step:
                self.handed |= ctrl.in_im(states)
            self.held = ctrl.codes(states, step, self.handed)
        elif bool(self.handed.any()):
            self.held[self.handed] = ctrl.codes(states[self.handed], step, self.handed[self.handed])
        return ctrl.controls[self.held]
