# The camera-size twin of heldout_wide.yaml (issue 30): the same routes rendered at 640x192,
# frozen before the geometric stage was tuned on it. The original: routes that span the
# speeds, mountings and lenses the world can now draw, never trained or validated on (training
# uses seeds 0-31, validation seed 100). Each route's settings are fixed here (not drawn), chosen
# for what the route exercises before any model was trained on the widened world or evaluated on
# these routes; frozen by its config hash (tcsfm_ros/evaluation/heldout.py, recorded in
# models/MODEL_CARD.md and test/evaluation/test_heldout.py). Render once:
#   tcsfm synth --heldout config/heldout_wide.yaml --out out/heldout_wide
seeds: [911, 912, 913, 914, 915, 916]
frames: 400             # per route unless the route says otherwise
width: 640              # a camera-sized twin (the networks still see 192x64)
height: 192
moving_objects: 3       # independently moving cars per route
routes:
  # Highway: 25-33 m/s at 10 Hz (2.5-3.3 m per frame) on a road of long straights and gentle
  # curves, no stops (the first stop lies beyond the route), a car's camera (1.65 m, level,
  # KITTI lens).
  911:
    speed_m_per_frame: [2.5, 3.3]
    first_stop_m: [5000.0, 6000.0]
    town: {straight_m: [150.0, 400.0], turn_deg: [8.0, 25.0], turn_radius_m: [400.0, 900.0]}
  # Highway without stops, a truck's camera: 2.3 m high, pitched 3 degrees down, 70 degree lens.
  912:
    speed_m_per_frame: [2.4, 3.2]
    first_stop_m: [5000.0, 6000.0]
    camera_height_m: 2.3
    pitch_deg: -3.0
    hfov_deg: 70.0
    town: {straight_m: [150.0, 400.0], turn_deg: [8.0, 25.0], turn_radius_m: [400.0, 900.0]}
  # Town driving seen at 4 Hz (frame rate as a speed factor: 0.75-3.75 m per frame).
  913:
    frame_rate_hz: 4.0
  # A wheeled robot: camera 0.35 m above the ground, 5 degrees down, 90 degree lens, 0.05-0.25
  # m per frame at 10 Hz.
  914:
    frames: 1000
    speed_factor: 0.17
    camera_height_m: 0.35
    pitch_deg: -5.0
    hfov_deg: 90.0
  # A faster robot: 0.5 m, 10 degrees down, rolled 2 degrees, 15 Hz, 0.08-0.4 m per frame.
  915:
    frames: 800
    speed_factor: 0.4
    frame_rate_hz: 15.0
    camera_height_m: 0.5
    pitch_deg: -10.0
    roll_deg: 2.0
  # A pitched wide lens: 1.2 m, 15 degrees down, 110 degrees, rolled -3 degrees.
  916:
    camera_height_m: 1.2
    pitch_deg: -15.0
    roll_deg: -3.0
    hfov_deg: 110.0
