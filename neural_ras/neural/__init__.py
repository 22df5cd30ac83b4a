"""Neural value functions: SIRENs trained on HJI-VI residuals (time-to-go form), wrapped behind the
:class:`neural_ras.value.ValueFunction` protocol."""

from neural_ras.neural.residuals import (
    NEURAL_KINDS,
    ValueSpec,
    avoid_residual,
    hji_residual,
    rclvf_residual,
    reach_residual,
    value_spec,
)
from neural_ras.neural.sampling import CollocationSampler
from neural_ras.neural.siren import InputEncoding, SineLayer, Siren, ValueNetwork
from neural_ras.neural.value_function import NeuralValueFunction, find_checkpoint, load_value_function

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
    "find_checkpoint",
    "hji_residual",
    "load_value_function",
    "rclvf_residual",
    "reach_residual",
    "value_spec",
]
