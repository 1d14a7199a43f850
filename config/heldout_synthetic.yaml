# The frozen held-out synthetic set: the routes every model is evaluated on and none is trained
# on (training uses seeds 0-7, validation seed 100). Chosen for route properties only (length,
# turns), before any model was evaluated on them; frozen by its config hash
# (tcsfm_ros/evaluation/heldout.py, recorded in models/MODEL_CARD.md).
seeds: [901, 902, 903]
frames: 1000            # 100 s at 10 Hz; 667-764 m per route, 5 turns of >= 20 degrees each
width: 192              # rendered at the shipped model's input size
height: 64
moving_objects: 3       # independently moving cars per route
