# @package _global_
# The inducing-point kinds SGPR and SVGP across inducing counts M, on the tetrahedron
# (Section 5), budget 200, 5 seeds batched:
#   python -m flockgp.run -m experiment=ablation_gp hydra/launcher=joblib_cores
# 2 kinds x 4 inducing counts = 8 jobs. The exact GP has no inducing points (gp.model.inducing
# is not one of its keys); its row is experiment=ablation_budget_kernel's at budget 200, rbf,
# gp/data=first, the same setting.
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
    dir: multirun/ablation_gp/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      gp: sgpr,svgp
      gp.model.inducing: 10,25,50,100
