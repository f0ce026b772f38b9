# Event-triggered (Umlauft and Hirche, TAC 2020): store where the posterior std is high.
defaults:
  - /schema/variance_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.gp.data.Variance
_partial_: true
threshold: 2.0       # store a sample where the latent posterior std (max over outputs) exceeds
                     # threshold x noise_std; a full data set replaces its smallest-LOO-variance point
acquire_until: null  # [s] no sample is stored after it; null: stops once no sample passes the rule
warmup: 5            # the first samples of each data set (at most the budget), stored whatever the rule says
replace: loo         # a full data set replaces: loo (its smallest leave-one-out variance: the
                     # point the others predict best) | oldest | largest_std (its largest LOO std)
