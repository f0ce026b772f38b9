"""flockgp: rigidity-based flocking control with Gaussian processes.

Implements Gamonal, Beckers, Pappas and Colombo, "Learning Rigidity-based Flocking Control with
Gaussian Processes": double-integrator agents on an infinitesimally and minimally rigid graph
follow u = -k_v script-L v - k_e R(z)^T e(z) - f_hat - mu (eq. control-law), where mu is the
posterior mean of one GP per agent and output dimension, learned online.
"""

from flockgp.errors import FlockConfigError

__version__ = "0.1.0"
__all__ = ["FlockConfigError", "__version__"]
