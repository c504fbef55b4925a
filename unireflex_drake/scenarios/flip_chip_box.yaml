# One teleoperated Flip Chip Box demonstration: push the box to the stop the left arm holds,
# pivot it upright against the stop.
flip_chip_box_demo:
  seed: 0
  task: flip_chip_box
