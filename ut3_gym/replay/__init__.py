"""Answers to the env's questions about a stream: computed by the network
(:mod:`~ut3_gym.replay.live`) or looked up in a table (:mod:`~ut3_gym.replay.tables`), and
the clairvoyant oracles that solve a table exactly (:mod:`~ut3_gym.replay.oracle`,
:mod:`~ut3_gym.replay.streaming_oracle`)."""
