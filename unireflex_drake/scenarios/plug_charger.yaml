# Named scenarios: each top-level key is a Scenario (unireflex_drake/scenario.py).
# Fields left out keep their dataclass defaults; `--override "{seed: 3}"` changes any of them.

# One teleoperated Plug Charger demonstration: lift the charger, plug it into the socket the
# left arm holds, let go.
plug_charger_demo:
  seed: 0
  task: plug_charger
