"""The names of the disturbance policies (:mod:`neural_ras.propagation.disturbances` implements them)."""

from __future__ import annotations

BASE_POLICIES: tuple[str, ...] = (
    "worst_case", "uniform", "bang_bang", "zero", "uniform_substep", "bang_bang_substep", "gradient",
)
PATTERNS: tuple[str, ...] = ("corner_<c>", "worst_of_<name>")


def check_policy(policy: str) -> str:
    """``policy`` if it names a disturbance policy (a ValueError listing them otherwise)."""
    if policy in BASE_POLICIES:
        return policy
    if policy.startswith("corner_") and policy[len("corner_"):].isdigit():
        return policy
    if policy.startswith("worst_of_") and len(policy) > len("worst_of_"):
        return policy
    raise ValueError(f"unknown disturbance {policy!r}; expected one of {list(BASE_POLICIES + PATTERNS)}")
