"""Gaussian-process layer: online data, the exact / SGPR / SVGP kinds, marginal-likelihood fits
and the cached posterior mean mu(rho | p, D_m) of the control law (17).

One GP per (agent, batch member, output), batched as (n, B, d) in the loop's layout.
"""

from flockgp.gp.data import OnlineDataset
from flockgp.gp.exact import Exact
from flockgp.gp.features import Inputs, gp_inputs, input_dim
from flockgp.gp.fit import FitOptions, Optimizer, exact_mll, minimize
from flockgp.gp.kernel_eval import FrozenKernel, freeze
from flockgp.gp.kernels import make_kernel, matern, product, rbf, rq, sum_
from flockgp.gp.learner import GPLearner
from flockgp.gp.models import GPModel, ModelKind, make_model
from flockgp.gp.modules import (
    ExactGPModule,
    SGPRModule,
    SVGPModule,
    initial_inducing,
    set_optimal_variational,
)
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior, GPCholeskyError, robust_cholesky
from flockgp.gp.sparse import SGPR, SVGP

__all__ = [
    "SGPR",
    "SVGP",
    "Affine",
    "CachedPosterior",
    "Exact",
    "ExactGPModule",
    "FitOptions",
    "FrozenKernel",
    "GPCholeskyError",
    "GPLearner",
    "GPModel",
    "Inputs",
    "ModelKind",
    "OnlineDataset",
    "Optimizer",
    "SGPRModule",
    "SVGPModule",
    "exact_mll",
    "freeze",
    "gp_inputs",
    "initial_inducing",
    "input_dim",
    "make_kernel",
    "make_model",
    "matern",
    "minimize",
    "product",
    "rbf",
    "robust_cholesky",
    "rq",
    "set_optimal_variational",
    "sum_",
]
