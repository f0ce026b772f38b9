# No unknown force: f = 0.
_target_: flockgp.disturbances.Disturbance
name: none
agents: {}
