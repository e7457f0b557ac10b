"""Pictures of an episode: the env's ``render()`` frame (:mod:`~ut3_gym.viz.frame`)."""
