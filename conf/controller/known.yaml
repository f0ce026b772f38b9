# The nominal law with the known model (the paper's figures' "known model"): f_hat = f, the plant's
# own disturbance (the oracle prior), which cancels the force exactly.
defaults:
  - nominal
  - _self_
name: known
prior: oracle
