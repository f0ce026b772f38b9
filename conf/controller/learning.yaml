# eq. (control-law): mu = posterior mean of the per-agent GPs of the `gp` group.
defaults:
  - nominal
  - _self_
name: learning
learn: true
