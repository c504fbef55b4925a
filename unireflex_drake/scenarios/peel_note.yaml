# One teleoperated Peel Note demonstration.
peel_note_demo:
  seed: 0
  task: peel_note
