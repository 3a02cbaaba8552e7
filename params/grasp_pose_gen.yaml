# Parameters of the grasp_pose_gen node (ROS 2 params-file format).
# Use: grasp_pose_gen node --ros-args --params-file params/grasp_pose_gen.yaml [-p name:=value ...]
# The section name matches a node named grasp_pose_gen in the root namespace; for a node started
# with -r __ns:=/robot use "/robot/grasp_pose_gen:" (or "/**/grasp_pose_gen:" for any namespace).
/**/grasp_pose_gen:
  ros__parameters:
    # Model directory (config.json + model.safetensors, and latent_bank.safetensors: the training
    # posteriors latents are drawn from; N(0, I) without one), relative to the working directory.
    model_path: models/default
    # Grasps generated per input pair, decoded as one batch.
    num_samples: 16
    # > 1: the num_samples grasps are representatives (k-medoids of their joints) of
    # num_samples x oversample draws, which cover the ways of holding the object more evenly
    # than the draws alone (held-out best-of-16 13.2 mm -> 12.7 mm at 2, 12.6 mm at 4), at the
    # cost of decoding that many more (about +0.2 ms per answer of 16 at 2, +1 ms at 4).
    # 1: the draws themselves. Sample 0 is always draw 0 (and a single sample is one draw).
    oversample: 2
    # Latents (which bank entry, and the normal draw) come from an RNG seeded by (seed, input
    # stamp, sample index): the same input always gets the same answer.
    seed: 0
    # Camera-frame convention of the input, and of the output:
    #   opengl  - x right, y up, z backwards (HO-3D's frame, the model's own);
    #   optical - ROS camera optical frame, x right, y down, z forward.
    input_convention: opengl
    # Pairing of object/pose with object/box by header stamp: 0.0 = exact stamps;
    # > 0 = the nearest stamps at most this many seconds apart.
    sync_slop: 0.0
    # Seconds a message waits for its partner before it is dropped (and counted).
    sync_timeout: 1.0
    # Capacity of each pairing queue and of the decode queue; the oldest is dropped when full.
    queue_size: 64
    # QoS of all four topics: reliable | best_effort, volatile, keep last qos_depth.
    qos_reliability: reliable
    qos_depth: 10
    # MANO shape coefficients copied into every HandGrasp (the model does not generate them).
    mano_betas: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # debug | info | warn | error (stderr and /rosout).
    log_level: info
    # Largest distance in metres of any box corner from the pose position; farther is rejected.
    max_box_offset: 0.5
    # Seconds between stats lines; 0 turns them off.
    stats_period: 10.0
    # Most grasp/markers messages per second, counted in input stamp time (so a replay draws the
    # same ones): RViz needs no more, and every MarkerArray of 16 samples is ~30 KB that DDS keeps
    # for seconds. grasp/hands still answers every pair. 0 draws markers for every answer.
    markers_max_rate: 30.0
