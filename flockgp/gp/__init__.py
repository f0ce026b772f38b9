"""Gaussian-process layer: online data, exact / sparse GPs, marginal-likelihood fits and the
cached posterior mean mu(rho | p, D_m) of the learning law, eq. (control-law)."""

from flockgp.gp.data import OnlineDataset
from flockgp.gp.exact import ExactGPModel, make_kernel
from flockgp.gp.features import gp_inputs, input_dim
from flockgp.gp.fit import fit_hyperparameters
from flockgp.gp.kernel_eval import FrozenKernel, freeze
from flockgp.gp.kernels import matern, product, rbf, rq, sum_
from flockgp.gp.learner import MODELS, GPLearner
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior, GPCholeskyError, robust_cholesky
from flockgp.gp.sparse import SGPRModel, SVGPModel, initial_inducing, set_optimal_variational

__all__ = [
    "MODELS",
    "Affine",
    "CachedPosterior",
    "ExactGPModel",
    "FrozenKernel",
    "GPCholeskyError",
    "GPLearner",
    "OnlineDataset",
    "SGPRModel",
    "SVGPModel",
    "fit_hyperparameters",
    "freeze",
    "gp_inputs",
    "initial_inducing",
    "input_dim",
    "make_kernel",
    "matern",
    "product",
    "rbf",
    "robust_cholesky",
    "rq",
    "set_optimal_variational",
    "sum_",
]
