# Paper, Section 5, 6 agents in 2D (agents 1, 3, 4):
#   f_1(v_1) = [300 sin(0.2 v_{1,y}), -200],  f_3(v_3) = [300 sin(0.2 v_{3,y}), -200],
#   f_4(v_4) = [-300 sin(0.2 v_{4,y}), 300 cos(0.2 v_{4,x})]
defaults:
  - /schema/disturbance_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.disturbances.Disturbance
name: six
agents:
  "1":
    x: [{fn: sin, of: v_y, amp: 300.0, freq: 0.2}]
    y: [{const: -200.0}]
  "3":
    x: [{fn: sin, of: v_y, amp: 300.0, freq: 0.2}]
    y: [{const: -200.0}]
  "4":
    x: [{fn: sin, of: v_y, amp: -300.0, freq: 0.2}]
    y: [{fn: cos, of: v_x, amp: 300.0, freq: 0.2}]
