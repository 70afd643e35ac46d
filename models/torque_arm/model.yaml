# A two-link planar arm in a vertical plane, driven by joint torques against gravity
# (Spong, Hutchinson & Vidyasagar, "Robot Modeling and Control", Sec. 7.3: uniform links).
# Schema: models/README.md. Regenerate: cargo xtask codegen torque_arm
name: torque_arm
description: >-
  Two-link arm in a vertical plane, joint angles q1 (from the horizontal), q2 (relative)
  and their rates, driven by joint torques against gravity: M(q) q'' + C(q, q') q' + g(q) = tau.
sample_period: 0.05         # [s]
horizon: 30                 # 1.5 s
parameters:
  m1: 2.0                   # link masses [kg]
  m2: 2.0
  l1: 0.5                   # link lengths [m]
  l2: 0.5
  g: 9.81                   # [m/s^2]
states: [q1, q2, dq1, dq2]
inputs: [tau1, tau2]
bounds:
  state:
    # Joint ranges of a shoulder-elbow arm; joint rates of a 1 rad/s class arm's limit x 3.
    min: [-pi/2, -2.5, -3, -3]
    max: [pi/2, 2.5, 3, 3]
  input:
    min: [-30, -12]         # [N m]: the shoulder holds the stretched arm (14.7 N m) with margin
    max: [30, 12]
weights:
  state: [10, 10, 0.1, 0.1]
  input: [0.01, 0.01]
disturbance_bound: 0.05     # [rad/s^2 and rad/s]
initial_state: [-pi/4, 0.5, 0, 0]
# safe_input: zero torque (the default): a real arm's fail-safe is its brakes, which this
# model does not have; the controller's safe mode and plant-sim's watchdog apply it.
tasks:
  hold_tip:
    description: put the tip at (0.6, 0.3) and hold it there against gravity
    target: [0.6, 0.3]
    duration: 3
