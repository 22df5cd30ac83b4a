"""The settings of Algorithm 1: mode, step, sub-steps, sampling and disturbance policies, seeds, the
stabilize budget, dtype and device, and the admissible control sets' own settings (what a run computes;
its threads are a :class:`~neural_ras.runtime.Runtime`'s)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from neural_ras.acs import SAMPLING_POLICIES, ACSSettings
from neural_ras.dtypes import torch_dtype
from neural_ras.propagation.im_level import IM_REFINE
from neural_ras.propagation.modes import AUTO, MODE_NAMES
from neural_ras.propagation.policies import check_policy
from neural_ras.validation import check_device, check_number

MAX_DRAWS = 256
"""Control signals per candidate above this are refused (the batch holds candidates x draws rows)."""
MAX_SUBSTEPS = 1000
"""RK4 sub-steps per held step above this are refused (a typo, not a setting: 1000 sub-steps of a
0.01 s step already resolve 10 us)."""


SAMPLING_CHOICES: tuple[str, ...] = (AUTO, *SAMPLING_POLICIES)
DETERMINISTIC_SAMPLING: tuple[str, ...] = ("center", "value_optimal")
"""Sampling policies that pick the same control whatever the random stream: every draw repeats draw 0."""


@dataclass(frozen=True)
class PropagationSettings:
    """Settings of Algorithm 1.

    Attributes:
        delta: sample-and-hold step in seconds; None: the mode's default (:meth:`Mode.delta
            <neural_ras.propagation.modes.Mode.delta>`: ``problem.frame_dt`` in paper mode, ``frame_dt / k``
            in robust mode). Every reach and avoid time must be a multiple of it.
        substeps: RK4 sub-steps per held step (the obstacles are checked at each).
        sampling: ACS sampling policy, see :func:`neural_ras.acs.sample` (``uniform`` is the paper's), or
            ``auto``: the mode's default (``uniform`` in paper mode, ``value_optimal`` in robust mode).
        mode: ``robust``, ``paper`` or ``auto`` (robust for a problem with a disturbance input, paper
            otherwise), resolved by :func:`neural_ras.propagation.modes.resolve_mode`.
        draws: control signals drawn per candidate, each with its own random stream (draw 0 is the
            paper's); a candidate is accepted when any draw succeeds. A deterministic sampling policy
            (:data:`DETERMINISTIC_SAMPLING`) draws one signal only, so it takes ``draws=1``.
        disturbance: realised disturbance (:mod:`neural_ras.propagation.disturbances`): ``worst_case``
            (the ``d*`` of the active value, as in Algorithm 1: the first in-band value among primary,
            windowed avoid, forever avoid, else the primary), ``uniform`` (random in the box),
            ``bang_bang`` (a random box corner each step), ``zero``, and the adversaries
            ``uniform_substep``, ``bang_bang_substep``, ``corner_<c>``, ``worst_of_<value>``, ``gradient``.
        stabilize_budget: seconds allowed in the stabilize-avoid block before BUDGET_EXHAUSTED (paper mode;
            robust mode's finish value has the problem's ``finish_horizon``).
        seed: seed of the control sampling.
        disturbance_seed: seed of random disturbances (None: ``seed``).
        im_refine: ``I_M``'s level is computed on the problem grid refined by this factor per dim.
        dtype, device: where the propagation runs.
        batch_rows: ``>= 1``, the most rows one step handles at once: a larger batch steps in blocks of this
            many (each row's run is its own, so no result depends on it; it bounds the step's temporaries).
        acs: the band and tolerances of the ACS.
    """

    mode: str = AUTO
    draws: int = 1
    delta: float | None = None
    substeps: int = 2
    sampling: str = AUTO
    disturbance: str = "worst_case"
    stabilize_budget: float = 30.0
    seed: int = 0
    disturbance_seed: int | None = None
    im_refine: int = IM_REFINE
    dtype: str = "float64"
    device: str = "cpu"
    batch_rows: int = 1 << 18
    acs: ACSSettings = field(default_factory=ACSSettings)

    def __post_init__(self) -> None:
        check_number("PropagationSettings.delta", self.delta, minimum=0, strict_minimum=True, allow_none=True)
        check_number("PropagationSettings.substeps", self.substeps, minimum=1, maximum=MAX_SUBSTEPS, integer=True)
        if self.sampling not in SAMPLING_CHOICES:
            raise ValueError(f"unknown sampling {self.sampling!r}; expected one of {SAMPLING_CHOICES}")
        if self.mode not in MODE_NAMES:
            raise ValueError(f"unknown mode {self.mode!r}; expected one of {list(MODE_NAMES)}")
        check_number("PropagationSettings.draws", self.draws, minimum=1, maximum=MAX_DRAWS, integer=True)
        if self.sampling in DETERMINISTIC_SAMPLING:
            self._check_draws(self.sampling)
        if not isinstance(self.disturbance, str):
            raise ValueError(f"PropagationSettings.disturbance must be a policy name, got {self.disturbance!r}")
        check_policy(self.disturbance)
        check_number("PropagationSettings.stabilize_budget", self.stabilize_budget, minimum=0, strict_minimum=True)
        check_number("PropagationSettings.seed", self.seed, integer=True)
        check_number("PropagationSettings.disturbance_seed", self.disturbance_seed, integer=True, allow_none=True)
        check_number("PropagationSettings.im_refine", self.im_refine, minimum=1, integer=True)
        check_number("PropagationSettings.batch_rows", self.batch_rows, minimum=1, integer=True)
        torch_dtype(self.dtype)
        object.__setattr__(self, "device", check_device("PropagationSettings.device", self.device))
        if not isinstance(self.acs, ACSSettings):
            raise ValueError(f"PropagationSettings.acs must be an ACSSettings, got {type(self.acs).__name__}")

    def checked_sampling(self, policy: str) -> str:
        """``policy`` (the run's sampling, ``auto`` resolved by its mode), with a ValueError when ``draws > 1``
        asks a deterministic policy for several signals."""
        if policy in DETERMINISTIC_SAMPLING:
            self._check_draws(policy)
        return policy

    def _check_draws(self, policy: str) -> None:
        if self.draws > 1:
            raise ValueError(
                f"draws={self.draws} with sampling {policy!r}: that policy picks the same control whatever the "
                "random stream, so every draw would repeat draw 0; use draws=1, or sampling='uniform' for "
                "several random signals"
            )

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the constructor's arguments, ``acs`` nested)."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any], strict: bool = False) -> PropagationSettings:
        """The settings :meth:`to_json` wrote (an unknown key is a TypeError naming it); ``strict``: every key
        (``acs``'s included) must be there, a ValueError naming the first missing one otherwise."""
        data = dict(data)
        if strict:
            _require(data, [f.name for f in fields(cls)], "")
            if not isinstance(data["acs"], Mapping):
                raise ValueError(f"acs must be a mapping of the ACS settings, got {data['acs']!r}")
            _require(data["acs"], [f.name for f in fields(ACSSettings)], "acs.")
        acs = data.pop("acs", {})
        if not isinstance(acs, Mapping):
            raise ValueError(f"acs must be a mapping of the ACS settings, got {acs!r}")
        return cls(**data, acs=ACSSettings(**acs))


def _require(data: Mapping[str, Any], keys: list[str], prefix: str) -> None:
    """A ValueError naming the first of ``keys`` missing from ``data``, and the first key that is none of them."""
    missing = [key for key in keys if key not in data]
    if missing:
        raise ValueError(f"{prefix}{missing[0]} is missing (every setting is recorded)")
    unknown = sorted(set(data) - set(keys))
    if unknown:
        raise ValueError(f"{prefix}{unknown[0]} is not a setting")
