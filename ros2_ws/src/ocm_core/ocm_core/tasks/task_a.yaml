# Task a of Liu et al. 2020 (section V.B): the robot moves from its initial pose to the
# blue cube and stays there until the episode ends; the other blocks are interference.
# The OTC is the EE hovering over the blue cube, i.e. where move(blue_cube) brings it.
# It does not terminate on success: every step in the matched configuration earns
# r_final, which is why the paper's average rewards for task a are positive.
name: task_a
description: move to the blue cube and stay there until the episode ends
objects:
  - {id: blue_cube, shape: cube, color: blue}
distractors:
  - {id: red_block, shape: cube, color: red}
  - {id: green_block, shape: cube, color: green}
placement:
  x: [0.35, 0.65]
  y: [-0.25, 0.25]
  min_separation: 0.09
target:
  reference: blue_cube
  members:
    blue_cube: {anchor: initial}
    # EE at top(blue) + HOVER_HEIGHT = centre + 0.025 + 0.10, pointing down.
    ee: {relative_to: blue_cube, offset: [0.0, 0.0, 0.125], quaternion: [0.0, 1.0, 0.0, 0.0]}
reward:
  r_final: 1.0
  invalid_action_penalty: -1.0
  execution_failure_penalty: -5.0
  linear: {step: -1.0, success: 1.0}
success:
  position_tolerance: 0.015
  orientation_tolerance: 0.1
max_steps: 40
terminate_on_success: false
