# One generated hand grasp: a MANO hand and its 21 joints, in the frame of the HandGraspArray that
# carries it (the frame of the input object).

# The 21 hand joints in metres, in HO-3D order:
#   0 wrist;
#   index  1, 2, 3, tip 17;
#   middle 4, 5, 6, tip 18;
#   little 7, 8, 9, tip 20;
#   ring   10, 11, 12, tip 19;
#   thumb  13, 14, 15, tip 16.
geometry_msgs/Point[21] joints

# MANO pose in radians: the global rotation as an axis-angle (3 values), then the 15 joint rotations
# as local axis-angles (15 x 3), as HO-3D's handPose.
float32[48] mano_pose

# MANO global translation in metres, in the array's frame, as HO-3D's handTrans.
geometry_msgs/Vector3 mano_trans

# MANO shape coefficients (the node's mano_betas parameter; the model does not generate them).
float32[10] mano_betas

# Which of the node's num_samples draws this is (0 .. num_samples - 1); sample 0 is the first draw.
# With ranking on, grasps are published best first, and sample_index still names the draw, so a
# replay gives the same grasp the same index.
uint32 sample_index

# Plausibility in [0, 1]: how typical this grasp's fingertip contact, thumb opposition and
# penetration are among the training grasps of boxes of this size (docs/grasp_quality.md); higher
# is better. -1 when the model has no quality calibration.
float32 score

# What was measured of the hand against the object's box.
GraspQuality quality

# The parallel-jaw gripper grasp derived from this hand (docs/grasp_quality.md).
GripperGrasp gripper
