"""Neural value functions: SIRENs trained on HJI-VI residuals (time-to-go form), wrapped behind the
:class:`neural_ras.value.ValueFunction` protocol.

The training module (:mod:`~neural_ras.neural.module`), its callbacks and the run-folder loaders
(:mod:`~neural_ras.neural.runs`) import Lightning and are imported from their modules."""

from neural_ras.neural.collocation import CollocationSampler
from neural_ras.neural.residuals import (
    NEURAL_KINDS,
    ValueSpec,
    avoid_residual,
    hji_residual,
    rclvf_residual,
    reach_residual,
    value_spec,
)
from neural_ras.neural.siren import InputEncoding, SineLayer, Siren, ValueNetwork
from neural_ras.neural.value_function import NeuralValueFunction

__all__ = [
    "NEURAL_KINDS",
    "CollocationSampler",
    "InputEncoding",
    "NeuralValueFunction",
    "SineLayer",
    "Siren",
    "ValueNetwork",
    "ValueSpec",
    "avoid_residual",
    "hji_residual",
    "rclvf_residual",
    "reach_residual",
    "value_spec",
]
