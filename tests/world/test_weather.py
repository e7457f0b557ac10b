"""The shifts beyond the first three (:mod:`ut3_gym.world.weather`) and their held-out tasks:
each is its clear twin where unshifted, deterministic, and changes the frame the way its
physics says; a held-out task is test-only."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from ut3_gym.tasks import ENVS_DIR, get_task, parse_task, tasks
from ut3_gym.world import weather
from ut3_gym.world.shifts import SHIFTS
from ut3_gym.world.stream import make_stream

HELD_OUT = {"Dusty": ("dust", "near"), "Snowy": ("snow", "far"), "Glare": ("glare", "far")}


def test_each_module_registers_its_shift_and_each_shift_has_a_held_out_task() -> None:
    names = {m.SHIFT.name for m in weather.MODULES}
    assert names == {shift for shift, _ in HELD_OUT.values()} and names <= set(SHIFTS)
    assert set(tasks(held_out=True)) == set(HELD_OUT)
    assert not set(tasks(held_out=False)) & set(HELD_OUT)
    for name, (shift, kind) in HELD_OUT.items():
        spec = get_task(name)
        assert (spec.shift, spec.held_out) == (shift, kind)
        assert len(spec.seeds.test) == 8 and spec.seeds.train == ()


@pytest.mark.parametrize("task", sorted(HELD_OUT))
def test_a_held_out_stream_is_its_clear_twin_where_unshifted(task: str) -> None:
    shifted, clear = make_stream(task, 4, length=40), make_stream("Clear", 4, length=40)
    np.testing.assert_array_equal(shifted.depth, clear.depth)  # same scene and path
    calm = shifted.intensity == 0
    np.testing.assert_array_equal(shifted.rgb[calm], clear.rgb[calm])
    hit = shifted.intensity > 0.3
    assert hit.any()
    assert not np.array_equal(shifted.rgb[hit], clear.rgb[hit])
    again = make_stream(task, 4, length=40, use_cache=False)
    np.testing.assert_array_equal(again.rgb, shifted.rgb)  # deterministic


def test_dust_is_ochre_and_snow_brightens_and_glare_lifts_the_darks() -> None:
    def shifted(task: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
        s, c = make_stream(task, seed, length=60), make_stream("Clear", seed, length=60)
        hit = s.intensity > 0.5
        assert hit.any()
        return s.rgb[hit].astype(float), c.rgb[hit].astype(float)

    dust, _ = shifted("Dusty", 4)
    r, g, b = dust[..., 0].mean(), dust[..., 1].mean(), dust[..., 2].mean()
    assert r > g > b  # the ochre airlight: blue absorbed
    snow, clear = shifted("Snowy", 6)
    low = snow.shape[1] * 3 // 4  # the road ahead, bottom quarter of the frame
    assert snow[:, low:].mean() > clear[:, low:].mean()  # settled snow whitens the ground
    glare, clear = shifted("Glare", 5)
    assert np.percentile(glare, 99.5) >= 250  # the sun clips the sensor
    assert glare.mean() < clear.mean() + 40  # the metered exposure darkens the rest


def test_a_held_out_task_has_no_train_split(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"held out .*no train split.*'val', 'test'"):
        gym.make("UT3Stream-Glare-v0")
    env = gym.make("UT3Stream-Glare-v0", split="test", length=3, backend="live")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    text = (ENVS_DIR / "glare.toml").read_text()
    path = tmp_path / "glare.toml"
    path.write_text(text.replace("[seeds]", '[seeds]\ntrain = "100:110"'))
    with pytest.raises(ValueError, match=r"held-out task .* has no train split"):
        parse_task(path)
    path.write_text(text.replace('held_out = "far"', 'held_out = "farther"'))
    with pytest.raises(ValueError, match="held_out"):
        parse_task(path)
