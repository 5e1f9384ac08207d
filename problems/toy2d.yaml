# A small, fast test problem: a 2-state nonlinear system whose whole state is
# the workspace, on a 6 x 4 grid with three regions and a short wall.
# Synthesizes in a few seconds; used by the unit tests and the CLI tests.
name: toy2d
state:
  x: {range: [0, 6]}
  y: {range: [0, 4]}
input:
  u1: [-1, -0.5, 0, 0.5, 1]
  u2: [-1, -0.5, 0, 0.5, 1]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
dynamics:
  x: u1 + 0.1*sin(y) + d1
  y: u2 + d2
tau: 1.2        # = 1.2 * cell size / max speed, as in the paper
workspace:
  dims: [x, y]
  cells: [6, 4]
  map: |
    .....2
    ..#...
    ..#.#.
    1....3
spec:
  formula: "G F p2 & G F p3 & (!p3 U p2)"
  start: p1
  transitions: all
synthesis:
  split: all
  valid_set: full     # the workspace is the whole state: projection would equal full
  max_iterations: 200
simulation: {seed: 0, cycles: 2, runs: 20}
