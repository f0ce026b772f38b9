# @package _global_
# Paper sec. 5.1, Fig. 2b's alignment variant (agent 1).
# Runs the three variants of the paper's figures: the learning law (the main run, eq.
# control-law), and beside it the nominal law with known model (known: f_hat = f) and with
# unknown model (nominal: f_hat = mu = 0), in compare/<variant>/; the comparison figures are in
# figures/.
defaults:
  - override /graph: triangle
  - override /disturbance: alignment200
  - override /controller: learning

compare: [known, nominal]
