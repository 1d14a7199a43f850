# vo_node on a robot: what you set for your robot, and nothing else.
#   ros2 run tcsfm_ros vo_node --ros-args --params-file config/vo_node.yaml \
#       -p model_path:=/path/to/model.pt -r image:=/camera/image_raw ...
# Every parameter not listed here (egomotion.*, input.*, scale.* other than the height, pft.*,
# inference.*, motion.*, ...) takes its default from the loaded model's run config: ours for
# our checkpoints, the authors' pipeline for their best_model.pt with model_preset:=authors_kitti.
# Listing one here would override the model's value, so add one only to change it on purpose
# (a -p on the command line, after --params-file, wins over this file as well). Every parameter
# with both defaults: docs/node.md#every-parameter. test/test_node_params.py keeps this file to
# declared parameters at their defaults that no preset changes.
/**:
  ros__parameters:
    # The model and where it runs.
    model_path: ''              # checkpoint (ours or the authors' best_model.pt); '' = shipped
    model_preset: ''            # the authors' best_model.pt needs 'authors_kitti'
    platform: ''                # car | ground_robot | handheld: geometry, step, motion prior in one
    device: auto                # auto | cpu | cuda | cuda:N
    # Input and outputs.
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
    # The camera on the robot: its pose in base_link and its height above the ground (the
    # metric scale comes from it). Measure them on your robot.
    camera:
      base_T_camera_xyz: [0.0, 0.0, 0.0]                                 # m, in base_link
      base_T_camera_rpy: [-1.5707963267948966, 0.0, -1.5707963267948966]  # rad: REP-103 optical
    scale:
      camera_height_m: 1.65     # KITTI 1.65 m, RobotCar 1.52 m
