# One exact GP per agent and output dimension (eq. (17)), hyperparameters by the exact
# marginal likelihood. The paper gives neither sampling period, budget, noise nor fitting.
defaults:
  - /schema/learner_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - model: exact     # the GP kind (gp/model): exact | sgpr | svgp
  - data: first      # the data policy (gp/data): first | window | variance
  - _self_
_target_: flockgp.gp.learner.GPLearner
budget: 200          # at most this many points per agent (the data-budget ablation axis)
seed: ${seed}
offline: false       # true: no online data; the learner is fitted by fit_offline (Python API)
schedule:            # when the learner samples, switches and refits (Assumption 2)
  _target_: flockgp.gp.learner.Schedule
  sample_every: 0.025  # [s] between measurements, the data set (10)
  update_every: 0.05   # [s] between data switches while new data arrive
  first_update: 0.05   # [s] of the first switch; null: update_every
  refit_growth: null   # refit hyperparameters (ML) when the data grew by this factor, and on the
                       # full budget; other switches recompute the posterior only (1.0: always;
                       # null: the kind's, 2.0 for the exact GP; for sgpr and svgp 1.25
                       # from gp.model.inducing=50 on, 1.0 below)
  refit_every: null    # K: refit at every K-th switch instead (refit_growth null); null: by growth
fit:                 # the hyperparameter fits
  _target_: flockgp.gp.fit.FitOptions
  optimizer: adam    # adam | lbfgs
  iters: 100         # optimizer iterations of the first fit (at most 100000)
  lr: null           # adam: the step size (null: 0.05); lbfgs: the first trial step's length,
                     # log coordinates for positive hyperparameters (null: 1, L-BFGS-B's)
  warm_iters: 20     # iterations of later fits, warm-started from the last hyperparameters (<= 100000)
  members: null      # K (exact GP): fit batch members 0..K-1 only, member b takes member b mod K's
                     # hyperparameters (a fit's cost stops growing with sim.batch); null: each its own
