# The Markov state of the paper (section III.A): poses of all objects, end-effector pose
# and gripper status.

# Number of world resets so far: a new value means a new episode (the reward node
# re-anchors the target configuration to the first scene of each episode).
uint32 episode
# Id of the world that published this scene, new at every start of the publishing node
# (a UUID). Together with `episode` it names an episode uniquely, even after a restart
# of the node resets `episode` to 0; empty when unknown (hand-written scenes).
string world_id
# Stamp and frame (the UR5 base frame, "base_link") of every pose below.
std_msgs/Header header
# All objects, task objects first (task-file order), then distractors.
ObjectState[] objects
# Pose of the end effector: the suction-cup tip (TCP).
geometry_msgs/Pose ee_pose
# True while the suction gripper is on.
bool gripper_closed
# Id of the object the gripper holds; empty when it holds nothing.
string held_object_id
# Counts up by one per scene of this publisher (0: not counted, e.g. in a service reply).
# Consumers that need "the scene after my command" wait for a newer one, never "the
# latest message, hopefully".
uint64 seq
# Perception's report on its inputs: task objects it has not seen (their poses above are
# the last ones seen, or the pose in the reset scene), and whether its newest detection is
# older than its staleness limit. Empty / false for the simulator's ground truth.
string[] missing_object_ids
bool stale
# Arm commands (trajectories and suction switches) the world had completed when the
# detections of this scene were taken (the sim node's ArmState / ObjectDetections
# counter). A client that saw its command complete as number n waits for a scene with
# commands_done >= n: the scene that reflects it. 0 where not counted.
uint64 commands_done
