"""The shipped systems, one file each."""

from neural_ras.dynamics.systems.cart1d import Cart1D
from neural_ras.dynamics.systems.double_integrator import DoubleIntegrator
from neural_ras.dynamics.systems.dubins3d import Dubins3D
from neural_ras.dynamics.systems.dubins4d import Dubins4D
from neural_ras.dynamics.systems.single_integrator import SingleIntegrator

__all__ = ["Cart1D", "DoubleIntegrator", "Dubins3D", "Dubins4D", "SingleIntegrator"]
