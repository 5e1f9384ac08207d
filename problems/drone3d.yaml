# A quadrotor in a 6 x 6 x 3 m hall as a velocity-controlled point mass: a
# crosswind that shears with altitude, and thrust that weakens with height.
# The whole state is the 3D workspace (no map: boxes of obstacles), so the
# valid set is the full one. A pillar stands in the west half of the hall and
# a wall 2 m high splits it in two: the drone flies over the wall.
name: drone3d
state:
  x: {range: [0, 6]}
  y: {range: [0, 6]}
  z: {range: [0, 3]}
input:
  u1: [-1, -0.5, 0, 0.5, 1]
  u2: [-1, -0.5, 0, 0.5, 1]
  u3: [-1, -0.5, 0, 0.5, 1]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
  d3: [-0.03, 0.03]
dynamics:
  x: u1 + 0.1*sin(z) + d1
  y: u2 + 0.1*cos(x) + d2
  z: u3*(1 - 0.05*z) + d3
tau: 1.2        # = 1.2 * cell size / max speed, as in the paper
workspace:
  dims: [x, y, z]
  cells: [6, 6, 3]
  obstacles:
    - {x: [1, 2], y: [2, 4]}    # a pillar, floor to ceiling
    - {x: [3, 4], z: [0, 2]}    # a wall across the hall, 2 m high
  regions:
    p1: [0, 0, 0]    # the landing pad
    p2: [5, 5, 0]    # a drop-off point on the floor behind the wall
    p3: [0, 5, 1]    # a shelf behind the pillar
spec:
  formula: "G F p2 & G F p3 & (!p3 U p2)"
  start: p1
  transitions: all
synthesis:
  split: all
  valid_set: full     # the workspace is the whole state
  max_iterations: 200
simulation: {seed: 0, cycles: 2, runs: 20}
