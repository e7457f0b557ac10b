"""The world: procedural street scenes, an exact ray caster, physical shifts, streams."""

from ut3_gym._internal.paths import cache_dir
from ut3_gym.world.stream import FPS, KINDS, Stream, make_stream

__all__ = ["FPS", "KINDS", "Stream", "cache_dir", "make_stream"]
