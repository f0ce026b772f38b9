# The exact GP of eq. (9), one per agent and output dimension, fitted by the exact marginal likelihood.
defaults:
  - /schema/exact_schema@_here_     # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.gp.exact.Exact
_partial_: true
kernel: ${kernel}
inputs: velocity     # state = p_i = [q_i, v_i] as in the paper | velocity | position (docs: results, ablations)
noise_std: 1.0       # std of the Gaussian measurement noise added to y_i
jitter: 1.0e-8       # first relative jitter tried when a Cholesky fails
