# A Franka Emika Panda from its URDF (example-robot-data), 7 velocity-driven joints.
# Schema: models/README.md. Regenerate: cargo xtask codegen panda
name: panda
description: >-
  Franka Emika Panda from its URDF (example-robot-data), its 7 joints driven by velocity;
  tool centre point (px, py, pz) and the joint angles as states.
sample_period: 0.1
horizon: 30
parameters:
  # The reach from the shoulder (joint 2, at height 0.333 m above the base): the URDF's
  # joint offsets from there to the tool centre point added up [m].
  shoulder: 0.333
  reach: 0.316 + 0.0825 + 0.384 + 0.0825 + 0.088 + 0.107 + 0.1034
states: [px, py, pz, q1, q2, q3, q4, q5, q6, q7]
inputs: [w1, w2, w3, w4, w5, w6, w7]
bounds:
  state:
    # `urdf`: the joints' position limits, read from the URDF by model.py's limits(p).
    min: [-reach, -reach, shoulder - reach, urdf, urdf, urdf, urdf, urdf, urdf, urdf]
    max: [reach, reach, shoulder + reach, urdf, urdf, urdf, urdf, urdf, urdf, urdf]
  input:
    # 0.3 rad/s: about an eighth of the URDF's 2.175 (joints 1-4) and 2.61 rad/s (5-7)
    # limits, a speed for working beside people (the UR5 models' choice).
    min: [-0.3, -0.3, -0.3, -0.3, -0.3, -0.3, -0.3]
    max: [0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
weights:
  state: [0.1, 0.1, 0.1, free, free, free, free, free, free, free]
  input: [0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
disturbance_bound: 0.02     # [m/s, rad/s]: as the UR5 models'
endpoint:
  states: [px, py, pz]
# Franka's "ready" pose.
initial_state: [endpoint, endpoint, endpoint, 0, -pi/4, 0, -3*pi/4, 0, pi/2, pi/4]
tasks:
  reach_front:
    description: the tool centre point to a point in front of the robot, 0.4 m up
    target: [0.5, 0.2, 0.4]
    duration: 8
