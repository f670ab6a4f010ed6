# Task d of Liu et al. 2020: red on blue, then yellow on red, then green on yellow.
name: task_d
description: stack red on blue, yellow on red, green on yellow
objects:
  - {id: blue_cube, shape: cube, color: blue}
  - {id: red_cube, shape: cube, color: red}
  - {id: yellow_cube, shape: cube, color: yellow}
  - {id: green_cube, shape: cube, color: green}
distractors:
  - {id: orange_block, shape: cube, color: orange}
  - {id: purple_block, shape: cube, color: purple}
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
max_steps: 40
