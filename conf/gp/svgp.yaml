# Variational sparse GP (ApproximateGP, learned inducing locations), fitted by the ELBO.
defaults:
  - exact
  - _self_
model: svgp
