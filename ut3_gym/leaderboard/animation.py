"""One episode as an animated GIF: the frame, the predicted depth, its error and the decisions.

The episode is played from the shipped tables (``backend="table"``) by a competitor entry of
``policies/`` (default: the learned scheduler); the pictures need the adapted weights, so the
episode's actions are replayed through a scratch :class:`~ut3_gym.replay.live.LiveBackend` (the
tables equal the live backend, so the replay sees the same weights). Each GIF frame shows

- the camera frame, the predicted depth (the colours of the contact sheets) and the error
  |d̂ − d| / d on the pixels with ground truth;
- below, the episode so far: abs_rel per frame against never adapting, the shift intensity, and
  the scheduler's decisions (TTT-k as bars of height log₂ k, resets as crosses).

Usage: ``python -m ut3_gym.leaderboard.animation [--task Night] [--stream-seed 1] [--entry
learned-ppo]
[--every 2] [--out docs/episode_night.gif]``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, cast

import gymnasium as gym
import numpy as np
import pandas as pd
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write
from ut3_gym._internal.plotting import PNG_SOFTWARE, check_replaceable_picture, colorize, pyplot
from ut3_gym._internal.schema import BOUNDS
from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.rollout import Policy, Predictor, rollout
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.envs.registration import env_id
from ut3_gym.model.checkpoint import CheckpointError, SourceModel
from ut3_gym.replay.live import Label, LiveBackend
from ut3_gym.replay.tables import TableError
from ut3_gym.tasks import POLICIES_DIR, get_task
from ut3_gym.ttt.engine import TTTConfig
from ut3_gym.world.sheet import depth_colormap
from ut3_gym.world.stream import Stream, make_stream

ERROR_MAX = 0.5
"""Relative depth error shown as the brightest colour of the error panel."""
DPI = 100


@dataclass(frozen=True)
class Episode:
    """An episode's stream, its trace and, per frame, the predicted depth."""

    stream: Stream
    entry: str
    trace: pd.DataFrame
    never: pd.DataFrame
    """The same stream played by ``never`` (the source model on every frame)."""
    ks: tuple[int, ...]
    source: SourceModel
    """The network the episode ran (its weights are replayed for the pictures)."""
    ttt_config: TTTConfig


def entry_policy(name: str, policies_dir: str | Path | None = None) -> Any:
    """The policy of the entry called ``name`` in ``policies/`` at its headline setting."""
    from ut3_gym.leaderboard.entries import entry_policy as policy_of
    from ut3_gym.leaderboard.entries import load_entries

    folder = Path(policies_dir) if policies_dir is not None else POLICIES_DIR
    for e in load_entries(folder):
        if e.name == name:
            return policy_of(e.policy, e.settings[e.headline], e.folder)
    raise ValueError(f"no entry named {name!r} in {folder}")


def play(
    task: str = "Night", stream_seed: int = 1, entry: str = "learned-ppo", policy: Any = None
) -> Episode:
    """Play ``entry`` (or ``policy``, shown under the name ``entry``) and ``never`` on a test
    stream from the shipped tables (an unknown ``task`` is a ``ValueError`` naming the tasks)."""
    get_task(task)  # gymnasium's NameNotFound had been a traceback
    env = gym.make(env_id(task), split="test", backend="table")
    u = cast(UT3StreamEnv, env.unwrapped)
    if u.init != "scratch":
        raise ValueError(f"{task}: only scratch-init episodes can be replayed for pictures")
    trace = rollout(env, policy if policy is not None else entry_policy(entry), stream_seed)
    never = rollout(env, make_policy("never"), stream_seed)
    stream = make_stream(task, stream_seed, len(trace))
    return Episode(stream, entry, trace, never, tuple(u.ks), u.source, u.ttt_config)


def depth_maps(episode: Episode) -> Iterator[np.ndarray]:
    """The predicted depth [H, W] of every frame under the weights the episode held (lazily)."""
    live = LiveBackend(episode.source, episode.ttt_config, "scratch")
    live.begin(episode.stream)
    label: Label = None
    n_actions = len(episode.ks) + 2
    for t, a in enumerate(episode.trace["action"].to_numpy()):
        _action_name(a, episode.ks)  # an action of the episode's set (−1 had read ks[−2])
        if a == n_actions - 1:
            label = None
        elif a > 0:
            label = live.adapt(label, t, episode.ks[a - 1])
        depth, _ = live.maps(label, t)
        yield depth


def error_colormap(pred: np.ndarray, depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """|d̂ − d| / d → uint8 RGB [H, W, 3] (inferno, 0 … :data:`ERROR_MAX`); no ground truth:
    grey. ``pred`` and ``depth`` [m] are real [H, W] arrays of one shape, ``valid`` a bool mask
    of it (a ``ValueError`` if not: a mismatch had been numpy's broadcast error)."""
    arrays = {"pred": np.asarray(pred), "depth": np.asarray(depth), "valid": np.asarray(valid)}
    shapes = {name: list(a.shape) for name, a in arrays.items()}
    if len({tuple(v) for v in shapes.values()}) > 1 or len(shapes["pred"]) != 2:
        raise ValueError(f"error_colormap: shapes {shapes}; valid: one [H, W] shape")
    kinds = {name: a.dtype.kind for name, a in arrays.items()}
    if kinds["pred"] not in "iuf" or kinds["depth"] not in "iuf" or kinds["valid"] != "b":
        raise ValueError(
            f"error_colormap: dtypes {[str(a.dtype) for a in arrays.values()]}; valid: real "
            "pred and depth [m], a bool valid mask"
        )
    err = np.abs(pred - depth) / np.where(valid, depth, 1.0)
    rgb = colorize("error", np.clip(err / ERROR_MAX, 0.0, 1.0))
    return (np.where(valid[..., None], rgb, 0.5) * 255).round().astype(np.uint8)


def _action_name(a: int, ks: tuple[int, ...]) -> str:
    """``skip``, ``TTT-k`` or ``reset``: the name of action ``a`` of an episode's action set
    (0 … len(ks) + 1); any other value is a ``ValueError`` (−1 had read "TTT-1", 9 been an
    IndexError)."""
    n = len(ks) + 1
    if isinstance(a, bool | np.bool_) or not isinstance(a, int | np.integer) or not 0 <= a <= n:
        raise ValueError(
            f"episode: action a = {a!r}; valid: 0 … {n} (skip, TTT-k of ks {tuple(ks)}, reset)"
        )
    if a == 0:
        return "skip"
    if a == len(ks) + 1:
        return "reset"
    return f"TTT-{ks[a - 1]}"


def render_frames(
    episode: Episode, depths: Iterator[np.ndarray], every: int = 1, limit: int | None = None
) -> Iterator[np.ndarray]:
    """uint8 RGB pictures of the episode, one per ``every``-th frame, at most ``limit``.

    ``depths`` is consumed lazily (frames after the last picture are never computed).
    """
    plt = pyplot()

    s, tr = episode.stream, episode.trace
    T, H, W = s.depth.shape
    ks = episode.ks
    panel_w = W / DPI  # one stream pixel per GIF pixel: small files, crisp frames
    panel_h = H / DPI
    gap, left, right = 0.06, 0.12, 0.12
    fig_w = left + 3 * panel_w + 2 * gap + right
    top_h, label_h, legend_h, strip_h, gap_h, dec_h, bottom = 0.42, 0.08, 0.2, 0.85, 0.05, 0.32, 0.3
    fig_h = top_h + panel_h + label_h + legend_h + strip_h + gap_h + dec_h + bottom
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=DPI)

    def axes(x: float, y_top: float, w: float, h: float) -> Any:
        return fig.add_axes((x / fig_w, 1 - (y_top + h) / fig_h, w / fig_w, h / fig_h))

    names = (
        "camera frame",
        "predicted depth (near bright)",
        f"error |d̂−d|/d, 0–{ERROR_MAX} (grey: sky)",
    )
    images = []
    for i, name in enumerate(names):
        ax = axes(left + i * (panel_w + gap), top_h, panel_w, panel_h)
        images.append(ax.imshow(np.zeros((H, W, 3), np.uint8), interpolation="nearest"))
        ax.set_axis_off()
        ax.set_title(name, fontsize=7, pad=2)
    title = fig.text(0.5, 1 - 0.12 / fig_h, "", ha="center", va="top", fontsize=8)
    x0, width = left + 0.38, 3 * panel_w + 2 * gap - 0.72
    y0 = top_h + panel_h + label_h + legend_h
    frames = np.arange(T)
    ax = axes(x0, y0, width, strip_h)
    ax.plot(frames, episode.never["abs_rel"], color="0.45", lw=1, ls="--", label="never")
    ax.plot(frames, tr["abs_rel"], color="tab:orange", lw=1.3, label=episode.entry)
    y_max = float(max(episode.never["abs_rel"].max(), tr["abs_rel"].max())) * 1.08
    ax.set_ylim(0, y_max)
    ax.set_xlim(-0.5, T - 0.5)
    ax.set_ylabel("abs_rel", fontsize=7, labelpad=2)
    ax.tick_params(labelsize=6, pad=1, labelbottom=False)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.fill_between(frames, 0, s.intensity, color="tab:blue", alpha=0.13, lw=0, label="shift s")
    ax2.set_ylim(0, 1.0)
    ax2.set_yticks([0, 1])
    ax2.set_ylabel("shift s", fontsize=7, color="tab:blue", labelpad=-4)
    ax2.tick_params(labelsize=6, pad=1, colors="tab:blue")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    handles += [
        Patch(color="tab:red", label="TTT-k (bar height: log₂ k + 1)"),
        Line2D([], [], marker="x", ls="", color="black", ms=4, lw=0.8, label="reset"),
    ]
    ax.legend(
        handles=handles, fontsize=6.5, loc="lower left", bbox_to_anchor=(0, 1.0), ncol=5,
        frameon=False, borderaxespad=0.1, handlelength=1.6, columnspacing=1.2,
    )  # fmt: skip
    # decisions: one bar per TTT frame, height log₂ k + 1 (k = 1 … 16); a cross per reset
    dec = axes(x0, y0 + strip_h + gap_h, width, dec_h)
    k = tr["k"].to_numpy()
    ttt = k > 0
    dec.bar(frames[ttt], np.log2(k[ttt]) + 1, width=0.85, color="tab:red")
    resets = tr["action"].to_numpy() == len(ks) + 1
    dec.scatter(frames[resets], np.full(resets.sum(), 0.6), marker="x", s=10, color="black", lw=0.8)
    dec.set_xlim(-0.5, T - 0.5)
    dec.set_ylim(0, np.log2(max(ks)) + 1.3)
    dec.set_yticks([1, np.log2(max(ks)) + 1], ["1", str(max(ks))])
    dec.set_ylabel("k", fontsize=7, labelpad=2)
    dec.tick_params(labelsize=6, pad=1)
    dec.set_xlabel("frame", fontsize=7, labelpad=1)
    cursors = [ax.axvline(0, color="black", lw=0.8), dec.axvline(0, color="black", lw=0.8)]
    canvas = fig.canvas
    shown = 0
    for t, pred in enumerate(depths):
        if limit is not None and shown >= limit:
            break
        if t % every:
            continue
        shown += 1
        row = tr.iloc[t]
        images[0].set_data(s.rgb[t])
        images[1].set_data(depth_colormap(pred, np.ones_like(pred, dtype=bool)))
        images[2].set_data(error_colormap(pred, s.depth[t], s.valid[t]))
        for c in cursors:
            c.set_xdata([t, t])
        a = int(row["action"])
        title.set_text(
            f"{s.task} test stream {s.seed} · {episode.entry} · frame {t} ({s.kind[t]}, "
            f"s = {s.intensity[t]:.2f}) · {_action_name(a, ks)} · abs_rel {row['abs_rel']:.3f} "
            f"(never {episode.never['abs_rel'].iloc[t]:.3f}) · {row['cost_ms']:.0f} ms"
        )
        canvas.draw()
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]
    plt.close(fig)


def write_gif(frames: Iterator[np.ndarray], out: str | Path, fps: float = 5.0) -> Path:
    """Write RGB frames as a looping GIF with one palette for all frames (no dithering).

    A shared palette lets the encoder store only what changed between frames. ``out`` ends in
    ``.gif`` and is written atomically (a link there is replaced, never written through); a
    file there that no ut3-gym command wrote is refused (:func:`check_replaceable_picture`);
    frames are uint8 RGB [H, W, 3] of one shape, ``fps`` a frame rate in ``BOUNDS["fps"]``.
    """
    from PIL import Image

    path = Path(out)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"write_gif: {path} must end in .gif")
    if isinstance(fps, bool) or not isinstance(fps, int | float):
        raise ValueError(f"write_gif: fps = {fps!r}; valid: a number of frames per second")
    BOUNDS["fps"].check(fps, "fps", "write_gif")
    rgb = list(frames)
    if not rgb:
        raise ValueError("no frames to write")
    first = rgb[0]
    same = all(isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3
               and f.shape == first.shape and f.shape[2] == 3 for f in rgb)  # fmt: skip
    if not same or 0 in first.shape:  # 0 × 0 frames had been PIL's "empty palette"
        raise ValueError(
            "write_gif: frames must be uint8 RGB arrays [H, W, 3] of one shape, H, W ≥ 1"
        )
    sample = np.concatenate(rgb[:: max(len(rgb) // 12, 1)], axis=0)
    palette = Image.fromarray(sample).quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    pictures = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in rgb]
    check_replaceable_picture(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save = {
        "save_all": True,
        "append_images": pictures[1:],
        "duration": round(1000 / fps),
        "comment": PNG_SOFTWARE.encode(),  # the project's mark (is_own_picture)
    }
    atomic_write(path, lambda f: pictures[0].save(f, format="GIF", loop=0, optimize=True, **save))
    return path


@checked
def episode_gif(
    out: str | Path,
    task: str = "Night",
    stream_seed: Annotated[int, Field(ge=0, le=int(BOUNDS["seed"].hi))] = 1,
    entry: str = "learned-ppo",
    every: Annotated[int, Field(ge=1, le=int(BOUNDS["stride"].hi))] = 2,
    fps: Annotated[float, Field(ge=BOUNDS["fps"].lo, le=BOUNDS["fps"].hi)] = 5.0,
    policy: Policy | Predictor | None = None,
    limit: Annotated[int, Field(ge=1, le=100_000)] | None = None,
) -> Path:
    """Play, replay and write the GIF of one episode (see the module doc).

    Args:
        out: the GIF's path.
        task: a task with shipped test tables.
        stream_seed: a test stream of the task.
        entry: the competitor (an entry name of ``policies/``), or the label of ``policy``.
        every: one picture per ``every`` frames.
        fps: pictures per second.
        policy: a policy object to play instead of ``entry``'s.
        limit: at most this many pictures (a short GIF, e.g. for a test).

    ``out`` is checked before the episode is played: a ``.gif`` path where no user's file is.
    """
    if Path(out).suffix.lower() != ".gif":
        raise ValueError(f"episode_gif: {out} must end in .gif")
    check_replaceable_picture(out)
    episode = play(task, stream_seed, entry, policy)
    return write_gif(render_frames(episode, depth_maps(episode), every, limit), out, fps)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m ut3_gym.leaderboard.animation",
        description="write one episode as an animated GIF",
    )
    ap.add_argument("--task", default="Night")
    ap.add_argument("--stream-seed", type=int, default=1, help="a test stream with a table")
    ap.add_argument("--entry", default="learned-ppo", help="an entry name of policies/")
    ap.add_argument("--every", type=int, default=2, help="show every n-th frame")
    ap.add_argument("--fps", type=float, default=5.0)
    ap.add_argument("--out", default="docs/episode_night.gif")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # one thread: the replay's small convolutions gain nothing from more
    try:
        path = episode_gif(args.out, args.task, args.stream_seed, args.entry, args.every, args.fps)
    except (ValueError, OSError, TableError, CheckpointError, FloatingPointError) as err:
        # one line and exit 2, as the ``ut3-gym`` command reports the same errors
        print(f"{ap.prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
