# Task c of Liu et al. 2020 (sorting): three cylinders go into the holed cubes of the
# same colour. The holed cubes are placed at random and stay where they start, so the
# OTC is instantiated per episode from the initial scene (anchor: initial).
# A cylinder in its hole stands on the table: same centre as the holed cube.
name: task_c
description: put each cylinder into the holed cube of its colour
objects:
  - {id: red_holed_cube, shape: holed_cube, color: red}
  - {id: green_holed_cube, shape: holed_cube, color: green}
  - {id: blue_holed_cube, shape: holed_cube, color: blue}
  - {id: red_cylinder, shape: cylinder, color: red}
  - {id: green_cylinder, shape: cylinder, color: green}
  - {id: blue_cylinder, shape: cylinder, color: blue}
distractors:
  - {id: yellow_block, shape: cube, color: yellow}
  - {id: orange_block, shape: cube, color: orange}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  reference: red_holed_cube
  members:
    red_holed_cube: {anchor: initial}
    green_holed_cube: {anchor: initial}
    blue_holed_cube: {anchor: initial}
    red_cylinder: {relative_to: red_holed_cube, offset: [0.0, 0.0, 0.0]}
    green_cylinder: {relative_to: green_holed_cube, offset: [0.0, 0.0, 0.0]}
    blue_cylinder: {relative_to: blue_holed_cube, offset: [0.0, 0.0, 0.0]}
reward:
  r_final: 20.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -10.0, success: 10.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 40
