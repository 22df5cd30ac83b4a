"""The neural form of ``neural-ras-ras``: trained networks drive Algorithm 1, the grid certifies.

    neural-ras-train problem=paper_di1 value=all output_dir=runs/paper_di1     # one subfolder per value
    neural-ras-ras problem=paper_di1 values=neural runs=runs/paper_di1

``runs`` is a folder holding one ``neural-ras-train`` run per value name, ``<runs>/<name>/`` with
its ``config.yaml`` and ``checkpoints/`` -- exactly what ``neural-ras-train value=all`` writes (or
single-value runs moved or linked there under their value names). The grid values (the ground
truth) come from ``grid_dir`` as for ``values=grid`` (solved and saved there when missing).

:func:`certified_run` runs :func:`neural_ras.certification.certify` (neural ACSs, every state
cross-checked against the grid values) and, with ``compare_grid``, the grid-only Algorithm 1 on the
same candidates for the overlap figures.

Neural stabilize rate (:func:`neural_problem`). The stabilize ACS demands ``dV_gamma/ds <
-hat_gamma V_gamma`` of the neural R-CLVF, whose gradient is off by its error: DI problem 2's
network's ``|dV/dx_2|`` is too small near ``x_2 = 0`` left of the origin, where every trajectory
coming from target 2 crosses, and the ACS there is empty at ``hat_gamma = 0.1`` though the grid's
has slack 0.05 (BENCHMARKS.md, "Neural RAS sets"). The neural runs may therefore demand the slower
rate ``stabilize_rate * hat_gamma`` (``stabilize_rate >= 0``: 1 is the problem's rate, 0 still
demands a strict decrease; DI problem 2 needs ``<= 0.8``, the benchmark uses 0.5). This is sound
for any rate: the rate only shapes the path into ``I_M``; a state is accepted only where the grid
places it in the grid's ``I_M`` (whose invariance under the grid's stabilize ACS at the problem's
``hat_gamma`` is what the RAS set rests on), after passing Algorithm 1's real target and obstacle
checks and the grid reach and avoid checks on the way.

Neural sampling buffer (:class:`NeuralMargin`). A network's zero level set and gradient are off by
up to its value error, so a trajectory that rides the network's level set (Algorithm 1's uniform
sampling drives interior states to the band and along it) leaves the true tube or runs its own ACS
empty near the deadline (the diagnosis in BENCHMARKS.md, "Neural RAS sets"). The neural runs
therefore keep a buffer: ``band_lower = sample_margin = K`` (in units of the step bound ``w``, see
:class:`neural_ras.acs.ACSSettings`), so that sampling aims ``K w`` inside the network's level
set where it can and falls back to the value-optimal control where it cannot. ``K`` is derived from
the networks' error against the grid values: ``K = factor * max |V_net - V_grid| / w_net`` over the
nodes of the verification band ``|V_grid| < band`` (every banded value, ``slices`` value times per
window); with ``factor = 1`` (default) the buffer covers the networks' worst value error there.
The buffer changes only which control is sampled; which states have an empty ACS (the RAS
membership) is decided by the untightened ACS, and every accepted state still passes Algorithm 1's
real target and obstacle checks and the grid cross-check, so any ``K`` is sound.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from neural_ras.acs import BANDED_KINDS, dynamics_terms, step_change_bound
from neural_ras.certification import CertificationSettings, CertifiedRAS, certified_robustness, certify
from neural_ras.grid.solver import SolverSettings, solve_value
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, propagate
from neural_ras.robustness import RobustnessReport
from neural_ras.run_verification import RunInputError, load_run
from neural_ras.value import ValueFunction


def load_neural_values(
    problem: Problem, runs_dir: str | Path | None, which: str = "best", device: str = "cpu"
) -> dict[str, NeuralValueFunction]:
    """``<runs_dir>/<name>`` for every ``problem.value_names()``, each checked to be that value of
    that problem (:class:`RunInputError` naming the folder otherwise)."""
    if runs_dir is None:
        raise RunInputError("values=neural needs runs=<folder> holding one neural-ras-train run per value name")
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise RunInputError(f"runs folder {runs_dir} does not exist (expected <runs>/<value name>/ training runs)")
    missing = [name for name in problem.value_names() if not (runs_dir / name).is_dir()]
    if missing:
        found = sorted(p.name for p in runs_dir.iterdir() if p.is_dir())
        raise RunInputError(
            f"{runs_dir} lacks runs {missing} (found {found}); train them with "
            f"neural-ras-train problem={problem.name} value=all output_dir={runs_dir}"
        )
    out: dict[str, NeuralValueFunction] = {}
    for name in problem.value_names():
        cfg, vf = load_run(runs_dir / name, which, device)
        if str(cfg.value) != name or str(cfg.problem.name) != problem.name:
            raise RunInputError(
                f"{runs_dir / name} holds value {cfg.value!r} of problem {cfg.problem.name!r}, "
                f"expected {name!r} of {problem.name!r}"
            )
        cap = vf.meta.get("divergence_cap", math.inf)
        if vf.kind == "rclvf" and cap is None:
            raise RunInputError(
                f"{runs_dir / name}: the R-CLVF was trained without value_settings.divergence_cap; "
                "Algorithm 1 needs it to tell D_gamma apart (retrain with a cap)"
            )
        out[name] = vf
    return out


@dataclass(frozen=True)
class NeuralMargin:
    """The sampling buffer of the neural ACSs (see the module docstring).

    Attributes:
        factor: ``K = factor * max(error_ratio.values())``.
        band: the verification band ``|V_grid| < band`` the error is measured on.
        error_ratio: per banded value, ``max |V_net - V_grid| / w_net`` on the band.
        margin: ``K``, in units of the step bound ``w``.
    """

    factor: float
    band: float
    error_ratio: dict[str, float]
    margin: float

    def apply(self, settings: PropagationSettings) -> PropagationSettings:
        """``settings`` with ``band_lower`` and ``sample_margin`` raised to at least ``K``."""
        acs = dataclasses.replace(
            settings.acs,
            band_lower=max(settings.acs.band_lower, self.margin),
            sample_margin=max(settings.acs.sample_margin, self.margin),
        )
        return dataclasses.replace(settings, acs=acs)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _window_times(problem: Problem, name: str, slices: int) -> list[float]:
    """``slices`` value times spanning the window in which Algorithm 1 reads value ``name``."""
    family, _, index = name.rpartition("_")
    if not index.isdigit():
        return [0.0]
    horizon = problem.reach_horizon(int(index)) if family == "reach" else problem.avoid_horizon(int(index))
    return [-horizon * k / (slices - 1) for k in range(slices)]


def neural_error_ratio(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    delta: float,
    band: float = 0.1,
    slices: int = 11,
    max_nodes: int = 40000,
) -> dict[str, float]:
    """``max |V_net - V_grid| / w_net`` over the grid nodes in ``|V_grid| < band`` (every
    ``stride``-th node per dim so at most about ``max_nodes``), per banded value of the problem,
    at ``slices`` value times of its window; ``w_net = delta * (|dV/dx| . alpha + |dV/dt|)`` from
    the network (what its ACS uses). 0 for a value with no node in the band."""
    if not (band > 0 and slices >= 2 and max_nodes >= 1 and delta > 0):
        raise ValueError(f"need band > 0, slices >= 2, max_nodes >= 1, delta > 0; got {band}, {slices}, "
                         f"{max_nodes}, {delta}")
    grid = problem.grid
    stride = max(1, math.ceil((math.prod(grid.shape) / max_nodes) ** (1.0 / grid.ndim)))
    nodes = grid.states(torch.float64)[tuple(slice(None, None, stride) for _ in grid.shape)]
    nodes = nodes.reshape(-1, grid.ndim)
    out: dict[str, float] = {}
    for name in problem.value_names():
        if neural_values[name].kind not in BANDED_KINDS:
            continue
        worst = 0.0
        for t in _window_times(problem, name, slices):
            reference = grid_values[name].value(nodes, t)
            near = torch.isfinite(reference) & (reference.abs() < band)
            if not bool(near.any()):
                continue
            x = nodes[near]
            values, grad_x, grad_t = neural_values[name].evaluate(x, t)
            width = step_change_bound(dynamics_terms(problem.dynamics, x), grad_x.to(x), grad_t.to(x), delta)
            error = (values.to(x) - reference[near]).abs()
            worst = max(worst, float((error / width.clamp_min(1e-12)).max()))
        out[name] = worst
    return out


def rclvf_at_network_offset(
    problem: Problem,
    grid_values: Mapping[str, GridValueFunction],
    neural_values: Mapping[str, NeuralValueFunction],
    settings: SolverSettings,
) -> dict[str, GridValueFunction]:
    """``grid_values`` with the grid R-CLVF solved again (on its grid, with ``settings``) at the offset
    ``a`` of the network's when the two differ by more than 1e-9, so that they compare one function.

    ``h = ||x - p|| - a``: R-CLVFs of two offsets differ by about the offsets' difference everywhere,
    and so do their ``I_M`` levels, which makes a sublevel-set comparison at one level meaningless.
    A network keeps the offset of the reference it was trained against (``neural-ras-train``), which a
    grid of another resolution need not share.
    """
    out = dict(grid_values)
    if "rclvf" not in grid_values or "rclvf" not in neural_values:
        return out
    offset = float(neural_values["rclvf"].spec.offset)
    grid_offset = grid_values["rclvf"].meta.get("a")
    if grid_offset is None or abs(float(grid_offset) - offset) <= 1e-9:
        return out
    rclvf_problem = dataclasses.replace(problem, grid=grid_values["rclvf"].grid, rclvf_offset=offset)
    out["rclvf"] = solve_value(rclvf_problem, "rclvf", settings)
    return out


def neural_margin(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    settings: PropagationSettings,
    factor: float = 1.0,
    band: float = 0.1,
) -> NeuralMargin:
    """The :class:`NeuralMargin` of these networks against these grid values (at ``settings``' step)."""
    if not (math.isfinite(factor) and factor >= 0):
        raise ValueError(f"the neural margin factor must be a finite number >= 0, got {factor!r}")
    delta = float(settings.delta if settings.delta is not None else problem.frame_dt)
    ratio = neural_error_ratio(problem, neural_values, grid_values, delta, band)
    return NeuralMargin(float(factor), float(band), ratio, factor * max(ratio.values(), default=0.0))


def neural_problem(problem: Problem, stabilize_rate: float) -> Problem:
    """``problem`` for the neural runs: ``hat_gamma`` scaled by ``stabilize_rate`` (finite, ``>= 0``;
    see the module docstring), everything else unchanged."""
    if not (math.isfinite(stabilize_rate) and stabilize_rate >= 0):
        raise ValueError(f"the neural stabilize rate must be a finite number >= 0, got {stabilize_rate!r}")
    return dataclasses.replace(problem, hat_gamma=stabilize_rate * problem.hat_gamma)


def certified_run(
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    certification: CertificationSettings | None = None,
    compare_grid: bool = True,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    margin: NeuralMargin | None = None,
    stabilize_rate: float = 1.0,
) -> CertifiedRAS:
    """:func:`certify` on ``states`` (``(N, n)``), with the grid-only run for the overlap when ``compare_grid``.

    The grid-only run uses ``problem`` and ``settings``; the neural runs use
    ``neural_problem(problem, stabilize_rate)`` and ``margin.apply(settings)`` when a ``margin`` is
    given (the certified result's ``settings`` say which).
    """
    grid_result = propagate(problem, grid_values, states, settings) if compare_grid else None
    neural_settings = margin.apply(settings) if margin is not None else settings
    return certify(neural_problem(problem, stabilize_rate), neural_values, grid_values, states, neural_settings,
                   certification, grid_result, track=track)


def certified_from_config(
    cfg: Mapping[str, Any],
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> tuple[RASResult, dict[str, Any]]:
    """``neural-ras-ras values=neural``: the certified run as configured (``cfg.certification``,
    ``cfg.compare_grid``, ``cfg.neural_margin``: ``factor`` null keeps ``ras``' band and sampling
    margin; ``cfg.neural_stabilize_rate``, null = 1); returns the certified :class:`RASResult` (its
    ``settings`` are the neural runs') and the report's extra fields (``certification``:
    :class:`CertificationReport` as JSON, ``neural_margin``, ``neural_stabilize_rate``)."""
    certification = CertificationSettings.from_config(dict(cfg["certification"]))
    margin, rate = neural_options_from_config(cfg, problem, neural_values, grid_values, settings)
    out = certified_run(
        problem, neural_values, grid_values, states, settings, certification, bool(cfg["compare_grid"]), track, margin,
        rate,
    )
    extra = {"values": "neural", "runs": str(cfg["runs"]), "certification": out.report.to_json(),
             "neural_margin": margin.to_json() if margin is not None else None, "neural_stabilize_rate": rate}
    return out.result, extra


def neural_options_from_config(
    cfg: Mapping[str, Any],
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    settings: PropagationSettings,
) -> tuple[NeuralMargin | None, float]:
    """The neural runs' sampling buffer and stabilize rate of a ``ras`` config (``cfg.neural_margin``:
    ``factor`` null = no buffer; ``cfg.neural_stabilize_rate``, null = 1). ``OmegaConf.load(config_dir() /
    "ras.yaml")`` gives the CLI's defaults, which the notebooks use."""
    margin_cfg = dict(cfg.get("neural_margin") or {})
    unknown = sorted(set(margin_cfg) - {"factor", "band"})
    if unknown:
        raise ValueError(f"unknown neural_margin settings {unknown}; expected some of ['band', 'factor']")
    margin = None
    if margin_cfg.get("factor") is not None:
        margin = neural_margin(problem, neural_values, grid_values, settings, float(margin_cfg["factor"]),
                               float(margin_cfg.get("band", 0.1)))
    return margin, stabilize_rate_from_config(cfg)


def experiment_name(problem_name: str, value: str) -> str | None:
    """``<problem>_<value>`` when ``conf/experiment`` ships a config of that name, else None."""
    from neural_ras.problem import config_dir

    name = f"{problem_name}_{value}"
    return name if (config_dir() / "experiment" / f"{name}.yaml").is_file() else None


def train_runs(
    problem_name: str,
    runs_dir: str | Path,
    names: Sequence[str],
    overrides: Sequence[str] = (),
    per_value: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Path]:
    """Train ``names`` of a problem into ``<runs_dir>/<name>`` (the layout :func:`load_neural_values` reads).

    Each value uses its shipped experiment config (``experiment=<problem>_<name>``) when there is
    one, else ``problem=<problem> value=<name>``, then ``overrides`` and ``per_value[name]`` (Hydra
    override strings, e.g. ``trainer.max_steps=200``). Returns name -> run folder.
    """
    from hydra import compose, initialize_config_dir

    from neural_ras.cli.train import train
    from neural_ras.problem import config_dir

    runs_dir = Path(runs_dir)
    out: dict[str, Path] = {}
    for name in names:
        experiment = experiment_name(problem_name, name)
        base = [f"experiment={experiment}"] if experiment else [f"problem={problem_name}", f"value={name}"]
        args = [*base, f"output_dir={runs_dir / name}", *overrides, *((per_value or {}).get(name, ()))]
        with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
            cfg = compose("train", overrides=args)
        train(cfg)
        out[name] = runs_dir / name
    return out


def stabilize_rate_from_config(cfg: Mapping[str, Any]) -> float:
    """``cfg.neural_stabilize_rate`` (null or absent = 1, the problem's ``hat_gamma``)."""
    rate = cfg.get("neural_stabilize_rate")
    return 1.0 if rate is None else float(rate)


def certified_robustness_from_config(
    cfg: Mapping[str, Any],
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
) -> RobustnessReport:
    """The robustness re-runs of ``neural-ras-ras values=neural``: the certified procedure as
    configured (the neural problem at ``cfg.neural_stabilize_rate``, the grid checks and finish rule of
    ``cfg.certification``) re-run on ``states`` ``(N, n)`` under ``cfg.robustness``' disturbance
    policies and seeds (:func:`neural_ras.certification.certified_robustness`); ``settings`` are the
    neural runs' (``RASResult.settings`` of the certified run)."""
    return certified_robustness(
        neural_problem(problem, stabilize_rate_from_config(cfg)),
        neural_values,
        grid_values,
        states,
        settings,
        CertificationSettings.from_config(dict(cfg["certification"])),
        range(int(cfg["robustness"]["seeds"])),
        list(cfg["robustness"]["policies"]),
    )
