# The office of the paper (Section VI) for a real robot: the controller must
# hold when the measured state is off by up to 2 cm and 0.01 rad
# (measurement_error), with every reach box at least 1 cm inside the valid
# places (margin). The simulation draws the measured state with the same noise.
#
# The rotation keeps the paper's assumption that the position does not move
# while the robot turns in place (reorient.disturbance, an explicit opt-in).
# Under the full disturbance, a turn of up to pi at the slowest guaranteed rate
# (0.3 - 0.03 rad/s) lasts 11.6 s and drifts the position by up to 0.58 m per
# axis, a third of a cell on each side. hierltl then finds no valid symbol on
# the first route: after 6 iterations its partition would need 19.7 GiB, over
# the memory budget (status max_memory).
name: office_robot
state:
  x: {range: [0, 33]}
  y: {range: [0, 20]}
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
tau: 4          # = 1.2 * max(33/20, 20/12) / 0.5
workspace:
  dims: [x, y]
  cells: [20, 12]
  map: |
    .........#..........
    ....3....#....4.....
    .........#..........
    .........#..........
    ######.#########.###
    ....................
    ....................
    ############.#######
    .........#..........
    ....................
    ....1....#....2.....
    .........#..........
spec:
  formula: "G F p2 & G F p4 & F p3 & (!p3 U p4)"
  start: p1
  transitions: all
  exclude: [[p1, p3], [p1, p4]]
  beta: 10      # suffix weight; P-MAS-TG's default, which the paper used. With beta = 1
                # the optimum is p1 (p2 p4 p3)^w (cost 70 < 104), see README.
synthesis:
  initial_split: {theta: 4}
  split: all
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
  margin: 0.01
  measurement_error: {x: 0.02, y: 0.02, theta: 0.01}
  max_iterations: 500
simulation: {seed: 0, cycles: 2, runs: 100, measurement_noise: {x: 0.02, y: 0.02, theta: 0.01}}
