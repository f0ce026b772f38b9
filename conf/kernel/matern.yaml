# ARD matern kernel with an outputscale, one per (agent, output) GP (gpytorch through flockgp.gp.kernels).
_target_: flockgp.gp.kernels.matern
_partial_: true
nu: 2.5
