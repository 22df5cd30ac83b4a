"""How admissible control sets are built: the band around each value's zero level, the half-space
form inside it, the sampling tightening and the tolerances (:class:`ACSSettings`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from neural_ras.validation import check_number

BANDED_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "reach_avoid")
HALFSPACE_FORMS: tuple[str, ...] = ("level", "paper")


@dataclass(frozen=True)
class ACSSettings:
    """How the ACS is built.

    The band: with ``w(x) = delta * (|dV/dx| . alpha(x) + |dV/dt|)``, where ``alpha`` is the
    dynamics' per-dimension speed bound (:meth:`ControlAffineDynamics.max_speed`), ``w`` bounds how
    much ``V`` can change along any trajectory in one sample-and-hold step of length ``delta``.
    A banded value imposes

    * no constraint where ``V < -band_lower * w`` (the state cannot reach the zero level within the
      next step, whatever the control: the paper's ``V < 0`` case);
    * the half-space where ``-band_lower * w <= V <= band_upper * w`` (the paper's ``V = 0`` case);
    * an empty set where ``V > band_upper * w`` (the paper's ``V > 0`` case); ``band_upper > 0``
      absorbs the ``O(delta^2)`` creep of a held control and interpolation error at the boundary.

    With ``band_lower >= 1`` a state entering the band from below has ``V <= 0`` at the end of
    that step. The band never affects soundness: Algorithm 1 checks the real target and obstacle
    functions along every trajectory.

    The half-space inside the band (``halfspace``):

    * ``paper``: ``a . u <= b``, i.e. ``dV/ds <= 0`` (eq. Value_constraint) everywhere in the band.
      Where the HJ equation holds with equality (the interior of a reach tube outside the target)
      ``b = min_u a . u``, so this set is the single optimal control and numerical error makes it
      empty about half of the time.
    * ``level`` (default): ``a . u <= b - (V + level_margin) / delta``, i.e. the first-order
      prediction ``V + delta dV/ds`` of the value at the end of the held step is
      ``<= -level_margin``: the paper's condition "the trajectory enters the zero sublevel set of
      ``V(., t + delta)``" per step. It equals ``paper`` on the zero level set (up to the margin),
      leaves slack ``-V / delta`` inside, and is satisfied by every control once ``V <= -w``
      (continuous with the unconstrained region below the band). States ride the boundary of a
      reach tube (the paper's Remark 1); the tiny ``level_margin`` keeps them on the inner side, so
      the real check ``r_i <= 0`` at the deadline is not decided by rounding.

    Sampling: on a reach tube's boundary the ACS is (numerically) the single optimal control, and
    a random control that uses all of the slack leaves the next step at the mercy of grid error.
    ``uniform`` and ``center`` therefore draw from the ACS with every banded ``b`` lowered by
    ``sample_margin * w / delta`` (the step aims ``sample_margin * w`` deeper) where that set is
    non-empty, and take the ACS control that decreases the primary value fastest elsewhere.
    Emptiness -- and so the RAS set's membership test -- always uses the untightened ACS.

    Closed half-spaces get ``closed_tol`` of slack (``a . u <= b + closed_tol``): on a reach tube's
    boundary ``b = min_u a . u`` exactly and rounding alone would otherwise empty the set.

    Attributes:
        band_lower: ``>= 0``, lower edge of the band in units of ``w``.
        band_upper: ``>= 0``, upper edge of the band in units of ``w``.
        halfspace: ``level`` or ``paper``, the constraint inside the band (see above).
        level_margin: ``>= 0``, ``level`` form: the step aims at ``V <= -level_margin``.
        sample_margin: ``>= 0``, tightening of the set uniform / center sampling draws from, in units of ``w``.
        closed_tol: ``>= 0``, slack of closed (non-stabilize) half-spaces.
        strict_margin: ``>= 0``, the strict stabilize inequality ``a.u < b`` is ``a.u <= b - margin``.
        vertex_tol: ``> 0``, vector controls: vertices are computed with every constraint tightened
            by this amount and then checked against the untightened ones.
        held_step_margins: robust mode tightens every grid value's half-space by its held-step margin
            (:mod:`neural_ras.acs.held_step`); paper mode never does.
    """

    band_lower: float = 1.0
    band_upper: float = 0.1
    halfspace: str = "level"
    level_margin: float = 1e-6
    sample_margin: float = 0.5
    closed_tol: float = 1e-9
    strict_margin: float = 1e-9
    vertex_tol: float = 1e-10
    held_step_margins: bool = True

    def __post_init__(self) -> None:
        if self.halfspace not in HALFSPACE_FORMS:
            raise ValueError(f"ACSSettings.halfspace must be one of {HALFSPACE_FORMS}, got {self.halfspace!r}")
        for name in ("band_lower", "band_upper", "level_margin", "sample_margin", "closed_tol", "strict_margin"):
            check_number(f"ACSSettings.{name}", getattr(self, name), minimum=0)
        check_number("ACSSettings.vertex_tol", self.vertex_tol, minimum=0, strict_minimum=True)
        if not isinstance(self.held_step_margins, bool):
            raise ValueError(f"ACSSettings.held_step_margins must be true or false, got {self.held_step_margins!r}")

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the constructor's arguments)."""
        return asdict(self)
