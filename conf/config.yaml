# flockgp: top-level config. `python -m flockgp.run graph=tetra kernel=matern`
# A graph chosen alone brings its matching disturbance through ${graph} (disturbance/<graph>.yaml).
defaults:
  - /schema/run_schema@_here_       # the typed schema of the top level (flockgp/cli/configs.py)
  - graph: tetra
  - disturbance: ${graph}
  - controller: learning
  - kernel: rbf
  - gp: exact
  - sim: default
  - bound: default    # Theorem 1's guarantee after a learning run; `~bound` skips it
  - viz: default
  - _self_
  - experiment: null   # after _self_, so that a preset's top-level keys (compare) win

seed: 0            # seeds the batch perturbations, measurement noise and GP initialisation
progress: true     # a bar on a terminal; elsewhere (a log, a notebook, a cluster job) a line every 10%, at most one every 5 s
compare: [nominal] # presets of conf/controller/ run beside `controller` (the claim: learning vs nominal); [] runs it alone
objective: lyapunov_normalized_final   # the metrics.json key that main() returns to sweepers
settle_tol: 1.0e-3 # settling time: first time after which V/V(0) stays below this
figures: true      # write figures/ (set false in large sweeps)
figure_format: png # png | pdf | svg (vector, for papers)
verbose: false     # show library warnings (on bad input, stderr is one line otherwise)
threads: auto      # torch intra-op threads: auto (1 below 65536 agent states n*B, else all cores) | N
resume: false      # true: reuse a run or sweep dir: a finished run of the same config is not run again

hydra:
  job:
    name: run                  # the log is run.log, whichever module holds the app
    chdir: false
  callbacks:
    sweep_summary:             # a multirun's job count, progress lines, report and count by status
      _target_: flockgp.cli.callbacks.SweepSummary
  run:
    # named by its graph, its controller and its overrides, shortened (-matern-b25-variance)
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${hydra:runtime.choices.graph}-${hydra:runtime.choices.controller}${flockgp_tag:}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}   # each job's overrides are in <subdir>/.hydra/overrides.yaml
  job_logging:                 # flockgp's start, progress and end lines: stderr and run.log
    formatters:
      console:
        format: "flockgp: %(message)s"
    handlers:
      console:
        formatter: console
        stream: ext://sys.stderr
    root:
      level: WARNING
    loggers:
      flockgp:
        level: INFO
