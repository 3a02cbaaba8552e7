# A parallel-jaw gripper grasp derived from one generated hand, in the frame of the message that
# carries it. How it is derived (contact points, centre, axes) is in docs/grasp_quality.md.
#
# Axis convention of `pose` and `pregrasp_pose` (MoveIt's grasp-pose habit): the pose is that of the
# gripper's parent link (the frame a planner moves), with
#   z: the approach direction, from the palm towards the object (`approach`);
#   y: the closing axis, the line through the two contact points, from the opposing finger(s)
#      towards the thumb;
#   x: y cross z (completes a right-handed frame).
# The fingertip centre (tool centre point) lies `gripper_tcp_offset` metres from the pose's origin
# along +z.

# The parent link's pose at the grasp.
geometry_msgs/Pose pose

# The same orientation, `pregrasp_distance` metres back along the approach: where a planner moves
# to before the final straight approach.
geometry_msgs/Pose pregrasp_pose

# Unit vector of the approach (the pose's z axis), in the message's frame.
geometry_msgs/Vector3 approach

# Opening between the two contact points, in metres.
float64 width

# PINCH: thumb tip against the index tip; POWER: thumb tip against the mean of the other fingertips
# that touch the object (a virtual finger).
uint8 PINCH = 0
uint8 POWER = 1
uint8 mode

# False when width exceeds the node's gripper_max_width (such grasps are dropped instead when the
# node's drop_infeasible parameter is true).
bool feasible
