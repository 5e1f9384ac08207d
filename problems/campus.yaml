# A campus: six buildings around a quad with a fountain, 40 x 24 cells of the
# office's size (66/40 x 40/24 = 1.65 x 1.667 m) and the office's unicycle.
# Each building has a door on the quad, off its centre line, and side doors to
# its neighbours in the same row (A-B, B-C at the top; D-E, E-F at the bottom);
# the regions are the centres of the buildings: p2 A, p3 B, p4 C on top,
# p1 D (the start), p5 E, p6 F below.
# The mission: reach E before ever entering A, patrol A and F forever, go on to
# B after every visit of A, come back to D after every visit of F, and never
# enter C (its labs are closed).
# Plan (either LTL backend): p1 (p5 p1 p2 p3 p6)^w, six routes of 15-27 steps.
name: campus
state:
  x: {range: [0, 66]}
  y: {range: [0, 40]}
  theta: {range: [-3.141592653589793, 3.141592653589793], periodic: true}
input:
  v: [-0.5, -0.25, 0, 0.25, 0.5]
  omega: [-0.3, -0.15, 0, 0.15, 0.3]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
  d3: [-0.03, 0.03]
dynamics:
  x: v*cos(theta) + d1
  y: v*sin(theta) + d2
  theta: omega + d3
tau: 4          # = 1.2 * max(66/40, 40/24) / 0.5, as in the office
workspace:
  dims: [x, y]
  cells: [40, 24]
  map: |
    ........................................
    .###########..############..###########.
    .#.........#..#..........#..#.........#.
    .#.........#..#..........#..#.........#.
    .#.......................#..#.........#.
    .#....2....#..#....3.....#..#....4....#.
    .#.........#..#.......................#.
    .#.........#..#..........#..#.........#.
    .#.........#..#..........#..#.........#.
    .###.#######..#####.######..#######.###.
    ........................................
    ..................####..................
    ..................####..................
    ........................................
    .#######.###..#######.####..###.#######.
    .#.........#..#..........#..#.........#.
    .#.........#..#..........#..#.........#.
    .#.......................#..#.........#.
    .#....1....#..#....5.....#..#....6....#.
    .#.........#..#.......................#.
    .#.........#..#..........#..#.........#.
    .#.........#..#..........#..#.........#.
    .###########..############..###########.
    ........................................
spec:
  formula: "G F p2 & G F p6 & (!p2 U p5) & G (p2 -> F p3) & G (p6 -> F p1) & G !p4"
  start: p1
  transitions: all
synthesis:
  initial_split: {theta: 4}
  split: all
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
  max_iterations: 500
simulation: {seed: 0, cycles: 2, runs: 100}
