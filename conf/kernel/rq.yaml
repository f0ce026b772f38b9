# ARD rq kernel with an outputscale, one per (agent, output) GP (gpytorch through flockgp.gp.kernels).
_target_: flockgp.gp.kernels.rq
_partial_: true
