# No unknown force: f = 0 (terms given on the command line make it a custom disturbance).
_target_: flockgp.disturbances.Disturbance
name: null     # "none" without terms, "custom" with them
agents: null
