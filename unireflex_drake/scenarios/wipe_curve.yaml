# One teleoperated Wipe (Curve) demonstration.
wipe_curve_demo:
  seed: 0
  task: wipe_curve
