# Horizon and numerics. The paper gives neither horizon nor sampling period.
defaults:
  - /schema/sim_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.simulate.SimConfig
T: 20.0            # horizon [s]
dt: 1.0e-3         # RK4 step [s]; accurate to ~1e-7 relative at the default gains
record_every: 10   # steps between records (memory stays bounded on long runs)
batch: 1           # K seeded copies in one tensor batch; member 0 is unperturbed
perturb_q: 20.0    # std of the initial-position perturbation of members 1..K-1
perturb_v: 2.0     # std of the initial-velocity perturbation
max_state: 1.0e8   # |q| or |v| beyond this marks the run diverged (below the initial state: refused)
device: cpu        # cpu | cuda | cuda:k
dtype: float64     # float64 | float32
compile: auto      # torch.compile the RK4 steps (learning too): true | false | auto (>= 200,000 steps; >= 10,000 at n*B >= 4096)
record_std: true   # record the posterior std of mu (f_std): O(m^2) per GP and record; false for large learning batches
