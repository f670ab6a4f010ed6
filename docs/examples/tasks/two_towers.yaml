# Example user task (docs/tasks.md): two towers at once, among distractors.
# 9 objects, 5 target members (the two bottom cubes stay), a 6-step plan.
name: two_towers
description: stack red on blue, and yellow on green then white on yellow
objects:
  - {id: blue_cube, shape: cube, color: blue}
  - {id: red_cube, shape: cube, color: red}
  - {id: green_cube, shape: cube, color: green}
  - {id: yellow_cube, shape: cube, color: yellow}
  - {id: white_cube, shape: cube, color: white}
distractors:
  - {id: orange_block, shape: cube, color: orange}
  - {id: purple_block, shape: cube, color: purple}
  - {id: gray_block, shape: cube, color: gray}
  - {id: brown_block, shape: cube, color: brown}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  towers:
    - [blue_cube, red_cube]
    - [green_cube, yellow_cube, white_cube]
reward:
  r_final: 20.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -20.0, success: 20.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 40
