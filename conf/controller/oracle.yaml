# f_hat = f, the plant's own disturbance: the paper's "nominal control law with known model".
defaults:
  - nominal
  - _self_
name: oracle
prior: oracle
