# A disturbance of your own, written on the command line, e.g.
#   python -m flockgp.run graph=custom disturbance=custom 'disturbance.agents={2:{x:[{const:20}]}}'
# or in a yaml file of this group (docs: the command line). With no terms, f = 0.
defaults:
  - /schema/disturbance_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.disturbances.Disturbance
name: null     # "custom" where there are terms, "none" where there are none
agents: null
