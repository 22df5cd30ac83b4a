"""Admissible control sets (ACS): half-spaces ``a . u <= b`` from any value function, their
intersection with the control box, emptiness, and sampling (the paper's section III).

Conventions (the paper's): ``V <= 0`` is good; the controller minimises ``V`` and the disturbance
maximises it. States ``(N, n)``, controls ``(N, m)``, disturbances ``(N, k)``; value time ``t <= 0``.

Half-spaces (one per value function, batched over states):

* reach / finite avoid / avoid forever (eqs. ReachACS, wtAvoidACS_finite, AvoidACS_infinite):
  ``a = dV/dx . G_u``, ``b = -dV/dt - dV/dx . (f + G_d d*)`` with ``d*`` the worst case of *that*
  value (``argmax_d dV/dx . G_d d``), so the half-space holds against every disturbance. The paper
  imposes it only "on the zero level set"; numerically that is a band around 0, see
  :class:`ACSSettings`.
* stabilize (eq. SCS_CLVF2): ``a . u < -hat_gamma V - dV/dx . (f + G_d d*)`` (strict), imposed
  everywhere in ``D_gamma``; outside ``D_gamma`` (``V >= divergence_cap`` or undefined) the set is
  empty. The strict inequality is represented as ``a . u <= b - strict_margin``.

The intersection of any number of half-spaces with the box is represented by its vertices
(:mod:`~neural_ras.acs.intersection`); :mod:`~neural_ras.acs.sampling` picks a control from it.
"""

from neural_ras.acs.halfspaces import (
    DynamicsTerms,
    HalfSpace,
    dynamics_terms,
    row_dot,
    stabilize_halfspace,
    step_change_bound,
    tightened,
    value_halfspace,
)
from neural_ras.acs.held_step import HeldStepBound, HeldStepCache, StepVariation
from neural_ras.acs.intersection import AdmissibleSet, contains, intersect
from neural_ras.acs.sampling import SAMPLING_POLICIES, sample
from neural_ras.acs.settings import BANDED_KINDS, HALFSPACE_FORMS, ACSSettings

__all__ = [
    "BANDED_KINDS",
    "HALFSPACE_FORMS",
    "SAMPLING_POLICIES",
    "ACSSettings",
    "AdmissibleSet",
    "DynamicsTerms",
    "HalfSpace",
    "HeldStepBound",
    "HeldStepCache",
    "StepVariation",
    "contains",
    "dynamics_terms",
    "intersect",
    "row_dot",
    "sample",
    "stabilize_halfspace",
    "step_change_bound",
    "tightened",
    "value_halfspace",
]
