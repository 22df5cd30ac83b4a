"""Algorithm 1 of the paper, batched: every candidate initial state is propagated at once.

Forward time ``s`` starts at 0 and advances in sample-and-hold steps of length ``delta``: at the
start of each step a control is drawn from the ACS and held (with the realised disturbance) over
the step, which is integrated with ``substeps`` classic RK4 sub-steps.

* Reach-avoid block (``s < t_{r,q1}``): the ACS is the intersection of target ``i``'s reach ACS
  (value read at ``s - t_{r,i}``, ``i`` the window holding the step), obstacle ``j``'s avoid ACS
  (read at ``s - t_{a,j}``, while ``s < t_{a,q2}``) and the forever-avoid ACS.
* Stabilize-avoid block (``s >= t_{r,q1}``): windowed avoid (while open), stabilize (R-CLVF, eq.
  SCS_CLVF2) and forever avoid, until the state enters ``I_M`` (and every avoid window is over) --
  then it is ACCEPTED -- or exhausts the step budget.

A state is removed in either block as soon as its ACS is empty, it leaves the grid (or a value is
undefined there), it misses a target at its deadline (``r_i > 0`` at ``t_{r,i}``), it enters an
obstacle (``c_j > 0`` at a step or sub-step point in window ``j``, or ``c > 0`` for the forever
obstacle at any such point), or it exhausts the stabilize budget. Every removal has a :class:`Reason` and a
time. Departures from the authors' MATLAB code follow the paper (docs/architecture.md, "Departures").

Random numbers are a counter-based hash of ``(seed, initial-state key, step, stream)``, where the
key is a hash of the initial state's bits (:func:`~neural_ras.propagation.streams.state_keys`), so a
state's trajectory does not depend on which other states share the batch: batched == per-state.

Modules: :mod:`~neural_ras.propagation.settings`, :mod:`~neural_ras.propagation.streams` (random
numbers), :mod:`~neural_ras.propagation.im_level`, :mod:`~neural_ras.propagation.stepper` (one step's
machinery), :mod:`~neural_ras.propagation.loop` (:func:`propagate`), :mod:`~neural_ras.propagation.result`.

Conventions: states ``(N, n)``, controls ``(N, m)``, disturbances ``(N, k)``; ``V <= 0`` is good.
"""

from neural_ras.propagation.im_level import EmptyIMError, compute_im_level
from neural_ras.propagation.loop import StepCheck, propagate
from neural_ras.propagation.policies import BASE_POLICIES, check_policy
from neural_ras.propagation.result import RASResult, Reason, Trajectory
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.propagation.stepper import RASStepper
from neural_ras.propagation.streams import hash_uniform, state_keys

__all__ = [
    "BASE_POLICIES",
    "EmptyIMError",
    "PropagationSettings",
    "RASResult",
    "RASStepper",
    "Reason",
    "StepCheck",
    "Trajectory",
    "check_policy",
    "compute_im_level",
    "hash_uniform",
    "propagate",
    "state_keys",
]
