"""What the ninth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the ninth probe*)."""

from __future__ import annotations

import json
import pickle
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ut3_gym.tasks import POLICIES_DIR


def _box(shape: list[int]) -> dict[str, Any]:
    n = int(np.prod(shape))
    values = "[" + " ".join(["1."] * n) + "]"
    return {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": "AAAA",
            "dtype": "float32", "_shape": str(shape), "low": values.replace("1.", "-1."),
            "high": values}  # fmt: skip


def _policy(name: str, module: str) -> dict[str, Any]:
    return {":type:": "<class 'abc.ABCMeta'>", ":serialized:": "AAAA", "__module__": module,
            "__init__": f"<function {name}.__init__ at 0x1>"}  # fmt: skip


@pytest.mark.parametrize("case", ["actions", "deep observation"])
def test_a_zip_whose_buffers_count_every_value_is_refused(tmp_path: Path, case: str) -> None:
    """10⁶ × 10 transitions of 4096 action (or 9-dimensional observation) values: 153 GiB."""
    from ut3_gym.agents.sb3.load import load_sb3

    data = {
        "policy_class": _policy("ActorCriticPolicy", "stable_baselines3.common.policies"),
        "n_steps": 10**6,
        "n_envs": 10,
        "observation_space": _box([1]) if case == "actions" else _box([1] * 8 + [4096]),
        "action_space": _box([4096]) if case == "actions" else _box([1]),
    }
    path = tmp_path / "x.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
    with pytest.raises(ValueError, match=r"transitions of \d+ observation and action values"):
        load_sb3(path, "ppo")


def _patched(tmp_path: Path, offset: int, value: int) -> Path:
    raw = bytearray((POLICIES_DIR / "sb3_ppo.zip").read_bytes())
    i = raw.find(b"PK\x01\x02")
    while i != -1:
        struct.pack_into("<H", raw, i + offset, value)
        i = raw.find(b"PK\x01\x02", i + 4)
    path = tmp_path / "x.zip"
    path.write_bytes(bytes(raw))
    return path


def _corrupt_deflate(src: Path, member: str, out: Path) -> Path:
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    raw = bytearray(out.read_bytes())
    with zipfile.ZipFile(out) as z:
        info = z.getinfo(member)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    raw[start + 5 : start + 60] = b"\xff" * 55
    out.write_bytes(bytes(raw))
    return out


@pytest.mark.parametrize("case", ["encrypted", "compression 97", "corrupt deflate"])
def test_a_malformed_zip_is_one_line(tmp_path: Path, case: str) -> None:
    from ut3_gym.agents.sb3.load import load_sb3

    if case == "encrypted":
        path = _patched(tmp_path, 8, 1)
    elif case == "compression 97":
        path = _patched(tmp_path, 10, 97)
    else:
        path = _corrupt_deflate(POLICIES_DIR / "sb3_ppo.zip", "data", tmp_path / "x.zip")
    with pytest.raises(ValueError, match="is not a Stable-Baselines3 zip"):
        load_sb3(path, "ppo")


def test_a_corrupt_recorded_archive_member_is_a_recorded_data_error(tmp_path: Path) -> None:
    from ut3_gym.world.recorded.common import RecordedDataError
    from ut3_gym.world.recorded.files import Files

    src = tmp_path / "src.zip"
    with zipfile.ZipFile(src, "w") as z:
        z.writestr("seq/00000000_img_front.jpg", bytes(range(256)) * 8)
    path = _corrupt_deflate(src, "seq/00000000_img_front.jpg", tmp_path / "img.zip")
    with pytest.raises(RecordedDataError, match=r"cannot read .*img\.zip:seq/00000000"):
        Files(path).read("seq/00000000_img_front.jpg")


def test_statistics_that_would_feed_infinite_observations_are_refused(tmp_path: Path) -> None:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from ut3_gym.agents.sb3.stats import load_vecnormalize

    rms = RunningMeanStd(shape=(8,))
    rms.mean, rms.var = np.zeros(8), np.zeros(8)
    path = tmp_path / "vn.pkl"
    state = {"norm_obs": True, "obs_rms": rms, "epsilon": 1e-300, "clip_obs": 1e308}
    path.write_bytes(pickle.dumps(state))
    with pytest.raises(ValueError, match=r"epsilon .* not in 1e-20 … 1.*clip_obs"):
        load_vecnormalize(path, n_obs=8)


PLUGIN = """
import numpy as np
class Shaped:
    def act(self, obs, info):
        return np.array([3])
"""


def test_a_plugin_action_error_names_its_entry(tmp_path: Path) -> None:
    from ut3_gym.envs.common import ActionError
    from ut3_gym.leaderboard import run_leaderboard

    policies = tmp_path / "policies"
    policies.mkdir()
    for name in ("never.toml", "oracle.toml"):
        (policies / name).write_text((POLICIES_DIR / name).read_text())
    (policies / "shaped_plugin.py").write_text(PLUGIN)
    (policies / "shaped.toml").write_text('name = "shaped"\npolicy = "shaped_plugin:Shaped"\n')
    with pytest.raises(ActionError, match=r"entry 'shaped' \(setting 0\) on Clear stream 1"):
        run_leaderboard(
            out_dir=tmp_path / "b", policies_dir=policies, task_names=["Clear"],
            progress=False, speeds=(), clocks=False, streams={"Clear": [1]},
        )  # fmt: skip
