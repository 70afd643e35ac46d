# The UR5 of example-robot-data's URDF with joints 2, 4, 6 locked (kinematics from the URDF).
# Schema: models/README.md. Regenerate: cargo xtask codegen ur5_urdf
name: ur5_urdf
description: >-
  UR5 from its URDF (example-robot-data), shoulder, wrist 1 and wrist 3 locked; base, elbow
  and wrist 2 driven by velocity; tool0 position (px, py, pz) and the three driven angles as
  states.
sample_period: 0.1          # [s], as the paper's physical set-up
horizon: 30
parameters:
  # The UR5's link lengths [m], as the URDF has them (its joint origins): only the state box
  # below uses them; the kinematics come from the URDF.
  d1: 0.089159
  a2: -0.425
  a3: -0.39225
  d4: 0.10915
  d5: 0.09465
  d6: 0.0823
  # Locked joints [rad]: shoulder raised 60 degrees above the horizontal, wrist 1 turned
  # so that the wrist points down with the elbow in the range below, wrist 3 at home.
  q2: -pi/3
  q4: -pi/2
  q6: 0
states: [px, py, pz, q1, q3, q5]
inputs: [w1, w3, w5]
bounds:
  state:
    # The flange lies within the summed link lengths of the shoulder (0, 0, d1):
    # R = |a2| + |a3| + d4 + d5 + d6 bounds every configuration, so px, py, pz never bind.
    # q1: one turn of the base. q3: elbow bent 20..137 degrees, away from the stretched
    # elbow singularity (q3 = 0) and from folding onto the upper arm. q5: +-90 degrees,
    # inside the wrist's cable-safe range.
    min: [-(d4 + d5 + d6 - a2 - a3), -(d4 + d5 + d6 - a2 - a3), d1 - (d4 + d5 + d6 - a2 - a3), -pi, 0.35, -pi/2]
    max: [d4 + d5 + d6 - a2 - a3, d4 + d5 + d6 - a2 - a3, d1 + (d4 + d5 + d6 - a2 - a3), pi, 2.4, pi/2]
  input:
    # 22.5 deg/s: an eighth of the UR5's 180 deg/s joint limit, a speed for working
    # beside people; it also keeps the linearisation error per sample small.
    min: [-pi/8, -pi/8, -pi/8]
    max: [pi/8, pi/8, pi/8]
weights:
  state: [0.1, 0.1, 0.1, free, free, free]
  input: [0.01, 0.01, 0.01]
disturbance_bound: 0.02     # [m/s, rad/s]: a tenth of the planar arm's, scaled to the UR5's size
endpoint:
  states: [px, py, pz]
initial_state: [endpoint, endpoint, endpoint, 0, pi/2, pi/4]
