# ARD rbf kernel with an outputscale, one per (agent, output) GP (gpytorch through flockgp.gp.kernels).
_target_: flockgp.gp.kernels.rbf
_partial_: true
