# @package _global_
# Paper, Section 5, 4 agents in 3D (agents 1 and 3 disturbed).
# Runs the three variants of the paper's figures: the learning law of Theorem 1 (the main run,
# eq. (17)), and beside it the controller presets `known` (the nominal law with known model,
# f_hat = f) and `nominal` (unknown model, f_hat = mu = 0), in compare/<variant>/; the
# comparison figures are in figures/.
defaults:
  - override /graph: tetra
  - override /disturbance: tetra
  - override /controller: learning

compare: [known, nominal]
