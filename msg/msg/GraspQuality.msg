# What the node measured of one generated hand against the object's oriented bounding box. The hand is
# modelled as 21 joint spheres and 20 bone capsules (radii in docs/grasp_quality.md). A box is
# not the object's surface: real grasps of curved objects also reach inside it, so these figures are
# judged against what the training grasps of boxes of that size do (see HandGrasp.score).

# Deepest penetration of any joint sphere or bone capsule into the box, in metres (0: none).
float32 penetration_depth

# Fingertips whose sphere surface lies within 5 mm of the box surface, in the order thumb, index,
# middle, ring, little.
bool[5] fingertip_contact

# Whether the thumb tip and at least one other fingertip touch the box on opposite sides of its centre.
bool thumb_opposed

# Whether every bone length and joint flexion lies within the range of the training hands (with the
# calibration's margins). UNKNOWN when the model has no quality calibration (an imported checkpoint).
uint8 ANATOMICAL_UNKNOWN = 0
uint8 ANATOMICAL_PLAUSIBLE = 1
uint8 ANATOMICAL_IMPLAUSIBLE = 2
uint8 anatomical
