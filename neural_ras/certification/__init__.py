"""Certified RAS sets: Algorithm 1 with neural ACSs, cross-checked step by step against grid values.

A trained network may be wrong; what neural_ras certifies must not be. :func:`certify` runs
Algorithm 1 (:func:`neural_ras.propagation.propagate`) with the admissible control sets of the
neural value functions and, inside the same batched loop, removes every state whose trajectory
the grid value functions (the ground truth) do not confirm. At the start of every step, at forward
time ``s`` and the state ``x = x(s)`` of each remaining trajectory:

* reach (:class:`GridReachCheck`, reason ``GRID_REACH``): for every target ``i`` whose window
  ``[t_{r,i-1}, t_{r,i}]`` holds ``s`` (its deadline included), ``V_{r,i}(x, s - t_{r,i}) <= tol``;
* avoid (:class:`GridAvoidCheck`, ``GRID_AVOID``): for the windowed obstacle ``j`` whose window
  ``[t_{a,j-1}, t_{a,j}]`` holds ``s``, ``V_{a,j}(x, s - t_{a,j}) <= tol``, and for the forever
  obstacle ``V_a^inf(x) <= tol`` at every step;
* finish (:attr:`CertificationSettings.finish`): a state is accepted only where the grid R-CLVF
  places it in the grid's ``I_M``: ``V_gamma(x) < l*_grid + tol`` with ``V_gamma(x)`` finite and
  below its divergence cap (in the stabilize block, every avoid window over).

  - ``finish = "grid"`` (default, :class:`GridFinishCheck`, reason ``ACCEPTED``): the grid decides
    when a state finishes, at the first step it places the state in its ``I_M``; the neural
    R-CLVF only drives the stabilize ACS (the run's own ``I_M`` test is switched off,
    ``im_level = -inf``). A state the neural R-CLVF calls finished but the grid does not keeps
    propagating within the step budget instead of being removed.
  - ``finish = "neural"`` (:class:`GridStabilizeCheck`, ``GRID_STABILIZE``): Algorithm 1's own
    test, neural ``V_gamma(x) < l*_neural``, finishes the state, and the grid removes the finished
    states outside its ``I_M``. The neural ``l*`` is the network's smallest value on the obstacle
    and domain-edge nodes, so one bad node or a network trained with another offset ``a`` moves it,
    and a state the grid does not confirm at that step is lost.

  Both accept only states the grid places in its ``I_M``. ``grid`` certifies every state ``neural``
  certifies (their trajectories agree up to the step ``neural`` accepts it, where ``grid``'s test
  holds too), at that step or earlier. :class:`GridFinishCheck` uses :func:`propagate`'s ``checks``
  hook with the reason ``ACCEPTED``: the states it flags leave the candidate set accepted.

The checks run batched inside :func:`propagate` through its ``checks`` hook: once per check and
step on the remaining states, no trajectory stored; the finish check runs last, after the reach
and avoid checks of the same step. The real target and obstacle checks of Algorithm 1 stay as they
are. Signs: ``V <= 0`` is good for every kind; value time ``t <= 0``. Shapes: states ``(N, n)``,
masks ``(N,)``.

Robustness: :func:`~neural_ras.certification.robustness.certified_robustness_reruns` re-runs the certified
procedure (neural ACSs and the grid checks, the finish rule included) on the certified states under
other disturbance realisations; :func:`~neural_ras.certification.robustness.robustness_reruns` does the
same for a plain Algorithm 1 run.

Tolerance (:class:`CertificationSettings`): grid values are known at nodes only, and multilinear
interpolation of a Lipschitz value can be off by up to the value's variation across the cell
(at a kink), plus the scheme's own error, which is of the same order on the grids used here. The
tolerance of each check is therefore local,
``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol`` with ``h_d`` the grid spacing and
``dV/dx`` the grid value's interpolated gradient: ``cells = 1`` (default) accepts a neural claim
the grid misses by at most one cell's worth of value change. ``cells = 0, abs_tol = 0`` is the
strict check. The same rule applies to the ``I_M`` level.

Diagnosis: :func:`explain_rejections` re-runs chosen states (e.g. those the grid-only run accepts
and the certified run rejects) with their trajectories recorded and tabulates, per state, the
reason and time of the removal, the half-space that emptied and how (above the band, an infeasible
half-space, their intersection), and the neural against the grid value, slack and gradient there
(:class:`~neural_ras.certification.diagnosis.RejectionTable`; ``scripts/bench_neural_ras.py --diagnose``).

Modules: :mod:`~neural_ras.certification.settings`, :mod:`~neural_ras.certification.checks`,
:mod:`~neural_ras.certification.certify`, :mod:`~neural_ras.certification.robustness`,
:mod:`~neural_ras.certification.diagnosis`, :mod:`~neural_ras.certification.neural_runs`.
"""

from neural_ras.certification.certify import CertificationReport, CertifiedRAS, certify, set_overlap
from neural_ras.certification.checks import (
    GRID_REASONS,
    GridAvoidCheck,
    GridFinishCheck,
    GridReachCheck,
    GridStabilizeCheck,
    confirmed,
    grid_checks,
    in_grid_im,
    value_and_tolerance,
)
from neural_ras.certification.diagnosis import RejectionTable, explain_rejections
from neural_ras.certification.gate import (
    GateReport,
    GateSettings,
    ScenarioBound,
    adversary_suite,
    clopper_pearson_upper,
    falsification_gate,
)
from neural_ras.certification.neural_runs import (
    NeuralMargin,
    certified_run,
    neural_error_ratio,
    neural_margin,
    neural_problem,
    rclvf_at_network_offset,
)
from neural_ras.certification.robustness import RobustnessReport, certified_robustness_reruns, robustness_reruns
from neural_ras.certification.settings import FINISH_RULES, CertificationSettings

__all__ = [
    "FINISH_RULES",
    "GRID_REASONS",
    "CertificationReport",
    "CertificationSettings",
    "CertifiedRAS",
    "GateReport",
    "GateSettings",
    "GridAvoidCheck",
    "GridFinishCheck",
    "GridReachCheck",
    "GridStabilizeCheck",
    "NeuralMargin",
    "RejectionTable",
    "RobustnessReport",
    "ScenarioBound",
    "adversary_suite",
    "certified_robustness_reruns",
    "certified_run",
    "certify",
    "clopper_pearson_upper",
    "confirmed",
    "explain_rejections",
    "falsification_gate",
    "grid_checks",
    "in_grid_im",
    "neural_error_ratio",
    "neural_margin",
    "neural_problem",
    "rclvf_at_network_offset",
    "robustness_reruns",
    "set_overlap",
    "value_and_tolerance",
]
