# @package _global_
# The data-budget x kernel x data-policy study on the tetrahedron (Section 5), 5 seeds batched:
#   python -m flockgp.run -m experiment=ablation_budget_kernel hydra/launcher=joblib_cores
# 4 kernels x 6 budgets x 3 policies = 72 jobs, each with the nominal law beside it. The 5
# batch members start at the paper's initial state and differ only in their measurement
# noise, so each is a seed (each member has its own GPs, data and noise). The report
# (summary.csv, summary.md, figures) is written into the sweep dir at the end.
defaults:
  - override /graph: tetra
  - override /disturbance: tetra
  - override /controller: learning

compare: [nominal]
figures: false
progress: false
sim:
  batch: 5
  perturb_q: 0.0
  perturb_v: 0.0
  record_std: false
hydra:
  sweep:
    dir: multirun/ablation_budget_kernel/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      kernel: rbf,matern,matern32,rq
      gp.budget: 10,25,50,100,200,400
      gp/data: first,window,variance
