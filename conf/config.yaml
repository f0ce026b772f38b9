# flockgp: top-level config. `python -m flockgp.run graph=tetra kernel=matern`
# A graph chosen alone brings its matching disturbance through ${graph} (disturbance/<graph>.yaml).
defaults:
  - graph: tetra
  - disturbance: ${graph}
  - controller: learning
  - kernel: rbf
  - gp: exact
  - sim: default
  - _self_
  - experiment: null   # after _self_, so that a preset's top-level keys (compare) win

seed: 0            # seeds the batch perturbations, measurement noise and GP initialisation
progress: true     # tqdm bar on long runs; off when stderr is not a terminal
compare: []        # presets of conf/controller/ run beside `controller`, e.g. [known, nominal]
objective: lyapunov_normalized_final   # the metrics.json key that main() returns to sweepers
settle_tol: 1.0e-3 # settling time: first time after which V/V(0) stays below this
figures: true      # write figures/ (set false in large sweeps)

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${hydra.job.override_dirname}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job_logging:
    root:
      level: WARNING
