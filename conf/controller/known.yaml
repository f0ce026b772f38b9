# The oracle under the name of the paper's figures, "known model" (f_hat = f).
defaults:
  - oracle
  - _self_
name: known
