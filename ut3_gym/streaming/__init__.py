"""The streaming protocol: a real clock, stale depth, no λ (``UT3StreamRT-<Task>-v0``)."""
