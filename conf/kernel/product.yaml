# A product composed in yaml: each part is a scaled ARD kernel.
_target_: flockgp.gp.kernels.product
_partial_: true
kernels:
  - {_target_: flockgp.gp.kernels.rbf, _partial_: true}
  - {_target_: flockgp.gp.kernels.matern, _partial_: true, nu: 2.5}
