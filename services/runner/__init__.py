"""The episode runner: ``doorway run`` (the main job) and the experiment harness's driver."""
