# Object poses as the camera reports them: the Kinect2 stand-in of the sim node.

# Stamp (sim time while the sim node is the time source) and frame: the camera's
# optical frame ("kinect2_rgb_optical_frame"). Every pose below is in this frame.
std_msgs/Header header
# Counts up by one per message of this publisher (gaps mean lost messages).
uint64 seq
# Id of the world, new at every start of the sim node (a UUID).
string world_id
# Number of world resets so far: a new value means a new episode.
uint32 episode
# Number of arm commands (trajectories, suction switches) the world has completed. A
# consumer that waits for the world after a command waits for a higher value.
uint64 commands_done
# Object ids, as in the task files, and their poses (object centres) in the camera frame.
string[] ids
geometry_msgs/Pose[] poses
