# The learning law of Theorem 1, eq. (17): mu = posterior mean of the per-agent GPs of the `gp`
# group (f_hat = 0: the GPs learn the whole force).
defaults:
  - nominal
  - _self_
name: learning
learner: ${gp}
