# Task b of Liu et al. 2020: pick the yellow cube and place it on the red cube.
name: task_b
description: pick the yellow cube and place it on the red cube
objects:
  - {id: red_cube, shape: cube, color: red}
  - {id: yellow_cube, shape: cube, color: yellow}
distractors:
  - {id: green_block, shape: cube, color: green}
  - {id: blue_block, shape: cube, color: blue}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  reference: red_cube
  members:
    red_cube: {anchor: initial}
    yellow_cube: {relative_to: red_cube, offset: [0.0, 0.0, 0.05]}
reward:
  r_final: 10.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -1.0, success: 1.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 20
