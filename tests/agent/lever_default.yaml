# The default joint under the earlier lever-only reading of the rotation actions
# (tests: random actions then push the bolt into the wall, so jams appear).
name: default-lever
episode:
  rotation_model: lever
