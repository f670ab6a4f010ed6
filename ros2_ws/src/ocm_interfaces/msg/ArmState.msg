# The arm's own state, as a UR5 driver reports it (sim node).

# Stamp (sim time) and frame of ee_pose: the UR5 base frame ("base_link").
std_msgs/Header header
# Counts up by one per message of this publisher.
uint64 seq
# Id of the world, new at every start of the sim node (a UUID).
string world_id
# Number of world resets so far.
uint32 episode
# As in ObjectDetections: arm commands the world has completed.
uint64 commands_done
# Joint names and angles (rad), the UR5's six joints in chain order.
string[] joint_names
float64[] joint_positions
# Pose of the suction-cup tip (TCP) in the base frame.
geometry_msgs/Pose ee_pose
# True while the suction is switched on.
bool suction_on
# The vacuum switch: true while the cup holds something with a seal.
bool vacuum_seal
