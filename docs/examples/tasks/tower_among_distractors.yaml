# Example user task (docs/tasks.md): a three-block tower among eight distractors.
# 11 objects, 3 target members (the blue cube stays where it starts), a 4-step plan.
name: tower_among_distractors
description: build the tower blue, red, yellow (bottom to top) among eight other blocks
objects:
  - {id: blue_cube, shape: cube, color: blue}
  - {id: red_cube, shape: cube, color: red}
  - {id: yellow_cube, shape: cube, color: yellow}
distractors:
  - {id: green_block, shape: cube, color: green}
  - {id: orange_block, shape: cube, color: orange}
  - {id: purple_block, shape: cube, color: purple}
  - {id: white_block, shape: cube, color: white}
  - {id: gray_block, shape: cube, color: gray}
  - {id: black_block, shape: cube, color: black}
  - {id: brown_block, shape: cube, color: brown}
  - {id: green_cylinder, shape: cylinder, color: green}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  towers:
    - [blue_cube, red_cube, yellow_cube]
reward:
  r_final: 20.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -20.0, success: 20.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 40
