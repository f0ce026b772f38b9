# f_hat = f, the true disturbance: the paper's "nominal control law with known model".
defaults:
  - nominal
  - _self_
name: oracle
model: oracle
