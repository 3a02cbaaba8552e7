# The grasps the node generated for one object pose + box pair (published on grasp/hands).

# stamp: the stamp of the input pair it answers; frame_id: the frame of the input, in which every
# joint and MANO translation below is expressed (in the node's input_convention).
std_msgs/Header header

# The id of the vision_msgs/Detection3D this answers (empty for an ObjectBox + PoseStamped pair).
string detection_id

# Name of the object: copied from the input ObjectBox, or for a detection the class id of its
# highest-scoring hypothesis (its id when it has none).
string object_name

# Identifier of the model that generated the grasps (from the model's metadata).
string model_id

# The grasps: best first (highest score) when the node's rank parameter is true, else in
# sample_index order. Fewer than requested when min_score or the approach cone left some out.
HandGrasp[] grasps

# How many grasps were asked for (num_samples of the node or of the request).
uint32 requested

# Empty when every requested grasp is published; otherwise why fewer are (e.g. "only 5 of 64 draws
# approach within 30 degrees of approach_direction").
string message
