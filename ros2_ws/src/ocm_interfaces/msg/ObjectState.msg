# One object of the scene, as perception (or the simulator's ground truth) sees it.

# Unique object id as used in task files, e.g. "red_cube".
string id
# Shape: one of the SHAPE_* constants.
string SHAPE_CUBE = "cube"
string SHAPE_CYLINDER = "cylinder"
string SHAPE_HOLED_CUBE = "holed_cube"
string shape
# Colour name, e.g. "red".
string color
# Bounding-box size in metres (x, y, z extents).
geometry_msgs/Vector3 size
# Side of the square vertical through-hole of a holed cube (m); 0 for other shapes.
float64 hole_side
# Pose of the object centre in the scene frame (header.frame_id of the SceneState).
geometry_msgs/Pose pose
