"""Shifts beyond the first three (:mod:`ut3_gym.world.shifts`), one module each, registered in
:data:`ut3_gym.world.shifts.SHIFTS` when this package is imported (task files are parsed after
it is, so a task may name any of them).

- :mod:`.dust` — a dust haze: Koschmieder's law with a coloured airlight and a spectral
  extinction (a *near* shift: fog's mechanism with new parameters);
- :mod:`.snow` — falling flakes with depth-dependent size and defocus, ground and tops whitening
  as snow settles, a bright veil (a *far* shift);
- :mod:`.glare` — a low sun in view: veiling glare, flare ghosts, exposure drop and clipping (a
  *far* shift).

Adding a shift here is one module with one :func:`~ut3_gym.world.shifts.register_shift` call,
named in :data:`MODULES`, and one ``envs/*.toml`` naming the shift. The physics and constants
are in ``docs/DESIGN.md``, *Physical models of the shifts*.
"""

from __future__ import annotations

from ut3_gym.world.weather import dust, glare, snow

MODULES = (dust, glare, snow)
"""The modules that register a shift, in registration order."""

__all__ = ["MODULES"]
