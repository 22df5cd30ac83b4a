"""Dynamics: the control-affine base class, the shipped systems and a name registry."""

from __future__ import annotations

from typing import Any

from neural_ras.dynamics.base import (
    DEFAULT_CONTROL_RESERVE,
    ControlAffineDynamics,
    resolved_control_reserve,
    with_control_reserve,
)
from neural_ras.dynamics.systems import Cart1D, DoubleIntegrator, Dubins3D, Dubins4D, SingleIntegrator

SYSTEMS: dict[str, type[ControlAffineDynamics]] = {
    "cart1d": Cart1D,
    "single_integrator": SingleIntegrator,
    "double_integrator": DoubleIntegrator,
    "dubins3d": Dubins3D,
    "dubins4d": Dubins4D,
}


def register_system(name: str, cls: type[ControlAffineDynamics]) -> None:
    """Make a user-defined system available to problem YAML files under ``name``."""
    if not (isinstance(cls, type) and issubclass(cls, ControlAffineDynamics)):
        raise TypeError(f"{cls!r} is not a ControlAffineDynamics subclass")
    SYSTEMS[name] = cls


def make_dynamics(system: str, **params: Any) -> ControlAffineDynamics:
    """Build a registered system by name with its constructor parameters."""
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; expected one of {sorted(SYSTEMS)}")
    try:
        return SYSTEMS[system](**params)
    except TypeError as err:
        raise ValueError(f"bad parameters {params} for system {system!r}: {err}") from err


__all__ = [
    "DEFAULT_CONTROL_RESERVE",
    "SYSTEMS",
    "Cart1D",
    "ControlAffineDynamics",
    "DoubleIntegrator",
    "Dubins3D",
    "Dubins4D",
    "SingleIntegrator",
    "make_dynamics",
    "register_system",
    "resolved_control_reserve",
    "with_control_reserve",
]
