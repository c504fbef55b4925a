# Named scenarios: each top-level key is a Scenario (unireflex_drake/scenario.py).
# Fields left out keep their dataclass defaults; `--override "{seed: 3}"` changes any of them.

# One teleoperated Wipe (Incline) demonstration (the README's main job).
wipe_incline_demo:
  seed: 0
  task: wipe_incline

# The real-time benchmark: the right hand starts holding the wiper on the board.
wipe_incline_benchmark:
  seed: 1
  task: wipe_incline
  duration: 3.0
  wipe_incline:
    start_in_contact: true
