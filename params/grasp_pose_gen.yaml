# Parameters of the grasp_pose_gen node (ROS 2 params-file format), with their defaults.
# Written by `grasp_pose_gen params --yaml` from the node's declarations; do not edit by hand.
# Use: grasp_pose_gen node --ros-args --params-file params/grasp_pose_gen.yaml [-p name:=value ...]
# The section matches a node named grasp_pose_gen in any namespace.
/**/grasp_pose_gen:
  ros__parameters:
    # Model directory (config.json, model.safetensors, latent_bank.safetensors), relative to the working directory. (any string)
    model_path: models/default
    # Grasps generated per input, decoded as one batch. (1 to 1024)
    num_samples: 16
    # Draws per published grasp: num_samples k-medoids representatives of num_samples x oversample draws cover the ways of holding more evenly; 1 publishes the draws. (1 to 16)
    oversample: 2
    # Threads that share the decoding and judging of each answer (the decoder thread and decode_threads - 1 workers that spin briefly between answers); the answer is the same, bit for bit, on any number. (1 to 64)
    decode_threads: 2
    # Latents come from an RNG seeded by (seed, input stamp, sample index): the same input always gets the same answer. (0 to 9223372036854775807)
    seed: 0
    # Camera-frame convention of the input and output: opengl (x right, y up, z backwards, HO-3D's) or optical (ROS camera optical frame). (opengl | optical)
    input_convention: opengl
    # Pairing of object/pose with object/box: 0 pairs exact stamps; > 0 pairs the nearest stamps at most this many seconds apart. (>= 0)
    sync_slop: 0.0
    # Seconds a message waits for its partner before it is dropped and counted. (> 0)
    sync_timeout: 1.0
    # An input stamp more than this many seconds before the newest one is a jump back in time (a looped bag, a restarted simulation): messages waiting from the old timeline are dropped. (> 0)
    time_jump_threshold: 1.0
    # Capacity of each pairing queue and of the decode queue; the oldest is dropped when full. (1 to 100000)
    queue_size: 64
    # Reliability of every topic (volatile, keep last qos_depth): reliable or best_effort. (reliable | best_effort)
    qos_reliability: reliable
    # History depth of every topic. (1 to 100000)
    qos_depth: 10
    # Most samples each output writer keeps, and how many a reliable reader may leave unacknowledged before publishing waits for it. (1 to 100000)
    output_max_samples: 256
    # MANO shape coefficients copied into every HandGrasp (the model does not generate them). (10 numbers)
    mano_betas: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # Severity threshold of the log on stderr and /rosout: debug, info, warn or error. (debug | info | warn | error)
    log_level: info
    # Largest distance (m) of any box corner from the pose position; a box farther out is rejected. (> 0)
    max_box_offset: 0.5
    # Seconds between stats lines; 0 turns them off. (>= 0)
    stats_period: 10.0
    # /diagnostics turns WARN when the p99 latency of a period's answers (input accepted to answer handed to DDS) passes this many seconds. (> 0)
    diagnostics_max_latency: 0.1
    # Most grasp/markers messages per second of input stamp time (a replay draws the same ones); 0 draws every answer. (>= 0)
    markers_max_rate: 30.0
    # Publish each object's grasps best first by score; false: in draw order. Without the model's quality calibration the draw order is kept. (true | false)
    rank: true
    # Grasps scoring below this are left out (the answer's message says how many); a positive value needs the model's quality calibration. (0.0 to 1.0)
    min_score: 0.0
    # Publish only grasps whose approach (wrist to palm centre) lies within approach_max_angle of this direction of the output frame, the best of 4 times as many draws; [0, 0, 0]: no constraint. (3 numbers)
    approach_direction: [0.0, 0.0, 0.0]
    # Half-angle (degrees) of the approach cone round approach_direction. (> 0.0, <= 180.0)
    approach_max_angle: 60.0
    # Steps of rigid refinement of each grasp against the object's box before it is judged (0: none). (0 to 1000)
    refine_steps: 0
    # Widest opening (m) of the parallel-jaw gripper; wider grasps are marked infeasible. (> 0)
    gripper_max_width: 0.08
    # Distance (m) from the gripper's parent link (the published pose) to its fingertip centre along the approach. (>= 0)
    gripper_tcp_offset: 0.1034
    # Distance (m) of the pre-grasp pose back along the approach from the grasp pose. (>= 0)
    pregrasp_distance: 0.1
    # Leave out grasps wider than gripper_max_width instead of publishing them marked infeasible. (true | false)
    drop_infeasible: false
    # Largest extent (m) of a detection's box; a larger detection is skipped and counted. (> 0)
    max_object_size: 1.0
    # Frame every answer is expressed in, through /tf and /tf_static; empty: the input's frame. (any string)
    target_frame: ''
    # Seconds of /tf history kept for lookups at an input's stamp. (> 0)
    tf_buffer_duration: 10.0
    # Seconds an input waits for its transform to target_frame before it is dropped and counted as no_transform. (>= 0)
    transform_timeout: 0.1
    # ROS's built-in parameter, accepted so that shared params files work; output stamps are input stamps, so it changes nothing. (true | false)
    use_sim_time: false
