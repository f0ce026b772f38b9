# Paper, Section 5, 4 agents in 3D (agents 1 and 3):
#   f_1(v_1) = [300 sin(0.2 v_{1,y}), 300 cos(0.2 v_{1,x}), 10]
#   f_3(v_3) = [300 sin(0.2 v_{3,y}), -200, 300 sin(0.2 v_{3,y})]
defaults:
  - /schema/disturbance_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.disturbances.Disturbance
name: tetra
agents:
  "1":
    x: [{fn: sin, of: v_y, amp: 300.0, freq: 0.2}]
    y: [{fn: cos, of: v_x, amp: 300.0, freq: 0.2}]
    z: [{const: 10.0}]
  "3":
    x: [{fn: sin, of: v_y, amp: 300.0, freq: 0.2}]
    y: [{const: -200.0}]
    z: [{fn: sin, of: v_y, amp: 300.0, freq: 0.2}]
