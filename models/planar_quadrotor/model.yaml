# A planar quadrotor (a quadrotor restricted to the x-z plane, two rotors): second order,
# underactuated, gravity. Schema: models/README.md. Regenerate: cargo xtask codegen planar_quadrotor
name: planar_quadrotor
description: >-
  Planar quadrotor: position (x, z), pitch theta and their rates, driven by the thrusts
  u1, u2 of its two rotors at +-arm from the centre; hovering needs u1 = u2 = mass g / 2.
sample_period: 0.05         # [s]
horizon: 30                 # 1.5 s
parameters:
  mass: 0.5                 # [kg]
  arm: 0.2                  # [m] rotor distance from the centre
  inertia: 0.01             # [kg m^2] about the pitch axis
  g: 9.81                   # [m/s^2]
states: [x, z, theta, vx, vz, omega]
inputs: [u1, u2]
bounds:
  state:
    min: [-3, 0, -pi/3, -3, -3, -5]
    max: [3, 4, pi/3, 3, 3, 5]
  input:
    min: [0, 0]             # [N]: rotors push only
    max: [5, 5]
weights:
  state: [1, 1, 0.1, 0.1, 0.1, 0.01]
  input: [0.01, 0.01]
disturbance_bound: 0.02     # [m/s^2, rad/s^2 and velocity units]
initial_state: [0, 1, 0, 0, 0, 0]
safe_input: [mass*g/2, mass*g/2]   # hover: zero thrust is outside the box and drops it
tasks:
  fly_to:
    description: fly to (1, 2) and hover there
    goal: {x: 1, z: 2}
    duration: 4
