# Test task (tests/sim/test_tower_learns.py): task d's four-block tower without the two
# distractors, so that MAPPO learns it in a test's budget. Geometry as task d: with two
# blocks on blue, the top block hanging from the cup over blue sits exactly at its target
# pose, the state issue 11 is about.
name: tower4
description: stack red on blue, yellow on red, green on yellow (no distractors)
objects:
  - {id: blue_cube, shape: cube, color: blue}
  - {id: red_cube, shape: cube, color: red}
  - {id: yellow_cube, shape: cube, color: yellow}
  - {id: green_cube, shape: cube, color: green}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  reference: blue_cube
  members:
    blue_cube: {anchor: initial}
    red_cube: {relative_to: blue_cube, offset: [0.0, 0.0, 0.05]}
    yellow_cube: {relative_to: red_cube, offset: [0.0, 0.0, 0.05]}
    green_cube: {relative_to: yellow_cube, offset: [0.0, 0.0, 0.05]}
reward:
  r_final: 20.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -20.0, success: 20.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 20
