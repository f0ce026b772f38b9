# @package _global_
# Paper, Section 5 (3 agents in 2D): Fig. 2b's alignment variant (agent 1).
# Runs the three variants of the paper's figures: the learning law of Theorem 1 (the main run,
# eq. (17)), and beside it the controller presets `known` (the nominal law with known model,
# f_hat = f) and `nominal` (unknown model, f_hat = mu = 0), in compare/<variant>/; the
# comparison figures are in figures/.
defaults:
  - override /graph: triangle
  - override /disturbance: alignment200
  - override /controller: learning

compare: [known, nominal]
