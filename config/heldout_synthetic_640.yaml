# The camera-size twin of heldout_synthetic.yaml (issue 30): the same seeds, routes and cars
# rendered at 640x192, a size cameras have, so that stages working on the input image (the
# geometric stage, the road step) can be judged; frozen before that stage was tuned on it.
# The original: the routes every model is evaluated on and none is trained
# on (training uses seeds 0-7, validation seed 100). Chosen for route properties only (length,
# turns), before any model was evaluated on them; frozen by its config hash
# (tcsfm_ros/evaluation/heldout.py, recorded in models/MODEL_CARD.md).
seeds: [901, 902, 903]
frames: 1000            # 100 s at 10 Hz; 667-764 m per route, 5 turns of >= 20 degrees each
width: 640              # a camera-sized twin (the networks still see 192x64)
height: 192
moving_objects: 3       # independently moving cars per route
