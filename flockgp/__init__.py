"""flockgp: rigidity-based flocking control with Gaussian processes.

Implements Gamonal, Beckers, Pappas and Colombo, "Learning Rigidity-based Flocking Control with
Gaussian Processes": double-integrator agents on an infinitesimally and minimally rigid graph
follow the control law of Theorem 1, eq. (17), u = -k_v script-L v - k_e R(z)^T e(z) - f_hat
- mu, where mu is the posterior mean of one GP per agent and output dimension, learned online
(:mod:`flockgp.gp`).

The run loop is ``flockgp.simulate.simulate`` (not re-exported here: the name would shadow the
module, which Hydra's ``_target_`` paths such as ``flockgp.simulate.SimConfig`` walk).
"""

from flockgp.control import FlockingController, closed_loop
from flockgp.disturbances import Disturbance
from flockgp.errors import NumericalError, ParameterError
from flockgp.graphs import Framework, framework, henneberg
from flockgp.integrate import odeint_rk4, rk4_step
from flockgp.layout import from_agent_major, to_agent_major
from flockgp.metrics import summary
from flockgp.priors import CallablePrior, Oracle
from flockgp.simulate import SimConfig, SimResult

__version__ = "0.1.0"
__all__ = [
    "CallablePrior",
    "Disturbance",
    "FlockingController",
    "Framework",
    "NumericalError",
    "Oracle",
    "ParameterError",
    "SimConfig",
    "SimResult",
    "closed_loop",
    "framework",
    "from_agent_major",
    "henneberg",
    "odeint_rk4",
    "rk4_step",
    "summary",
    "to_agent_major",
    "__version__",
]
