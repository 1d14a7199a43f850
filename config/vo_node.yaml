# vo_node parameters (ros2 run tcsfm_ros vo_node --ros-args --params-file config/vo_node.yaml).
# Nested keys are the dotted parameter names (egomotion.iterations, scale.mode, ...); the core
# sections mirror tcsfm_ros.core.config field by field and are validated there. The model's own
# settings (resolution, depth range, parameterisation, warp convention) come from the checkpoint.
/**:
  ros__parameters:
    model_path: ''              # checkpoint (ours or the authors' best_model.pt); '' = shipped
    model_preset: ''            # the authors' best_model.pt needs 'authors_kitti'
    device: auto                # auto | cpu | cuda | cuda:N
    queue:
      mode: latest              # latest: bounded, drops counted (robots); all: nothing dropped
      size: 1                   # frames held in latest mode (1: latency <= 2x tracker time)
    image_transport: raw        # raw: subscribe 'image'; compressed: 'image/compressed'
    frames:
      odom: odom
      base: base_link
    publish_tf: true            # odom -> base_link, when tf2_ros is importable
    path:
      max_length: 1000          # poses kept in the published Path
    depth:
      resolution: network       # network: depth at network size; input: upsampled to the image
    points:
      publish: false            # depth/points (PointCloud2, optical frame) for Nav2 layers
      decimation: 4
    diagnostics:
      period_s: 1.0
      stall_s: 10.0             # a frame in hand longer than this is reported as a stall
    lost_quality: 0.3           # photometric residual above which tracking counts as lost
    executor: auto              # auto (events where rclpy has it) | events | single_threaded
    egomotion:
      iterations: 4             # feedback-coupled passes
      average_forward_inverse: true
      average: se3              # se3 (mean on SE(3)) | vector ((xi_fwd - xi_inv) / 2, the authors')
      integration: warp         # warp (inverse of the warp transform) | se3_exp (the authors')
      window: causal            # causal | centred (the paper's; output one frame late)
      refine: 'off'             # off | photometric (pose refinement; docs/eval/refine.md)
      refine_iterations: 4      # LM iterations per pyramid level
      refine_levels: 3          # pyramid levels, coarse to fine
      refine_huber: 0.04        # Huber threshold on the grey residual (intensities in [0, 1])
      refine_damping: 0.0001    # initial Levenberg-Marquardt damping
      refine_min_step: 1.0e-05  # a level stops once every step is below this
    scale:
      mode: camera_height       # network | camera_height | fixed
      camera_height_m: 1.65     # KITTI 1.65 m, RobotCar 1.52 m
      fixed_scale: 1.0          # metres per network unit in fixed mode
      filter_window: 9          # temporal median over this many frames
      max_ground_angle_deg: 5.0
      min_ground_pixels: 50
      ground_normals: central   # central | dnet (DNet's four-neighbour normals, the authors')
    pft:
      mode: 'off'               # off | per_frame | continual
      epochs: 20
      average_last: 0           # 0: min(5, epochs); else 1..epochs
      learning_rate: 0.0002
      prior_weight: 0.1
    camera:
      base_T_camera_xyz: [0.0, 0.0, 0.0]                                 # m, in base_link
      base_T_camera_rpy: [-1.5707963267948966, 0.0, -1.5707963267948966]  # rad: REP-103 optical
    input:
      stride: 1                 # process every k-th frame
      crop: false               # crop to the network's aspect ratio instead of squashing
      max_gap_s: 5.0            # a stamp jump forward beyond this restarts tracking (0: never)
      flip_post_process: false  # also run depth on the mirrored image and blend (2x depth cost; not with PFT)
      resize: area              # area (OpenCV INTER_AREA) | lanczos (Pillow, the authors')
      jpeg_quality: 0           # 1..100: JPEG round trip before the networks (the authors': 75)
      intrinsics_scaling: model # model | pixel_centre | plain (the authors')
    inference:
      dtype: float32            # float32 | float64 (conformance, debugging; slower)
      backend: auto             # auto (fastest installed: openvino, onnxruntime, else torch) | torch | onnxruntime | openvino
      threads: 0                # intra-op threads of every backend; 0 = the cores this process may use
      inter_op_threads: 1       # inter-op pool (1: the forwards are one chain of operators)
    motion:                     # motion prior of a ground vehicle, in base_link (docs/eval/motion.md)
      model: free               # free | planar | nonholonomic (on the arc of the yaw change)
      max_tilt_deg: 0.5         # per-frame roll and pitch kept by planar / nonholonomic
      max_climb: 0.05           # vertical motion kept, fraction of the step length
      allow_reverse: false      # nonholonomic may drive backwards (sign from the estimate)
      reverse_frames: 3         # ... after this many frames in a row pointing the other way
      min_step_m: 0.05          # shorter steps do not vote on the direction nor count
      contradiction_deg: 30.0   # a step turned more than this is counted (diagnostics)
