# @package _global_
# The event-triggered policy's own choices at small budgets, on the tetrahedron and the six
# agents (Section 5), 5 seeds batched, T = 20 s:
#   python -m flockgp.run -m experiment=ablation_policy hydra/launcher=joblib_cores
# 2 scenes x 3 budgets x 4 thresholds x 3 replacement rules = 72 jobs, each with the nominal
# law beside it; the refit schedule and the warmup are the defaults (refits at data doublings,
# 5 samples), swept by adding e.g. gp.schedule.refit_every=1,4 or gp.data.warmup=0,10. The
# data stop at 15 s (Assumption 2). Each disturbance is its graph's own.
defaults:
  - override /graph: tetra
  - override /controller: learning
  - override /gp/data: variance

compare: [nominal]
figures: false
progress: false
gp:
  data:
    acquire_until: 15.0
sim:
  batch: 5
  perturb_q: 0.0
  perturb_v: 0.0
  record_std: false
hydra:
  sweep:
    dir: multirun/ablation_policy/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      graph: tetra,six
      gp.budget: 10,25,50
      gp.data.threshold: 1,2,3,4
      gp.data.replace: loo,oldest,largest_std
