# Example user task (docs/tasks.md): sorting and stacking at once, among distractors.
# Each cylinder goes into the holed cube of its colour, and the yellow cube onto the
# green cube. 9 objects, 6 target members, a 6-step plan.
name: stack_and_sort
description: put each cylinder into the holed cube of its colour and the yellow cube on the green cube
objects:
  - {id: red_holed_cube, shape: holed_cube, color: red}
  - {id: blue_holed_cube, shape: holed_cube, color: blue}
  - {id: red_cylinder, shape: cylinder, color: red}
  - {id: blue_cylinder, shape: cylinder, color: blue}
  - {id: green_cube, shape: cube, color: green}
  - {id: yellow_cube, shape: cube, color: yellow}
distractors:
  - {id: orange_block, shape: cube, color: orange}
  - {id: purple_block, shape: cube, color: purple}
  - {id: white_block, shape: cube, color: white}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  inside:
    red_cylinder: red_holed_cube
    blue_cylinder: blue_holed_cube
  on_top_of:
    yellow_cube: green_cube
reward:
  r_final: 20.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -10.0, success: 10.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 40
