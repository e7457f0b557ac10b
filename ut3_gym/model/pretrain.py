"""Source pretraining on ``Clear`` training streams (never on shifted ones).

Joint objective (UT³'s Y-network): L = λ_T·L_T + λ_uSS·L_uSS with L_T the log-L1 depth loss on
valid pixels and L_uSS the heteroscedastic reconstruction loss (eq. 5) on a patch-masked copy.
λ_T = 1 and λ_uSS = 0.5: both terms are O(1) nats/log-metres at the start; halving L_uSS keeps
the depth features in charge of the shared encoder while the S head still learns a calibrated
σ (measured: ``docs/RESULTS.md``, *Source model*).

The run is a pure function of its :class:`PretrainConfig`: batch indices, augmentations and masks
of step i come from generators seeded by (seed, i), so an interrupted run resumes from its last
saved state and finishes with the same weights.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shlex
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ut3_gym._internal.files import read_json
from ut3_gym._internal.paths import path_kind
from ut3_gym._internal.schema import check_stream_pixels
from ut3_gym._version import __version__
from ut3_gym.metrics import batch_errors
from ut3_gym.model.calibration import Calibration, stream_calibration
from ut3_gym.model.checkpoint import (
    CHECKPOINT_KIND,
    SOURCE_CHECKPOINT,
    load_checkpoint,
    manifest_path,
    save_checkpoint,
)
from ut3_gym.model.config import ModelConfig
from ut3_gym.model.inference import to_tensor
from ut3_gym.model.losses import (
    apply_mask,
    log_l1_loss,
    patch_normalize,
    random_patch_mask,
    uss_loss,
)
from ut3_gym.model.network import UT3Net, count_parameters
from ut3_gym.model.pretrain_config import PretrainConfig, calibration_seeds
from ut3_gym.model.protocol import DepthModel
from ut3_gym.tasks import get_task
from ut3_gym.world.stream import WORLD_VERSION, make_stream


@dataclass(frozen=True)
class Dataset:
    rgb: np.ndarray  # [N, H, W, 3] uint8
    depth: np.ndarray  # [N, H, W] float32
    valid: np.ndarray  # [N, H, W] bool


def load_frames(task: str, seeds: list[int], length: int, desc: str) -> Dataset:
    """Render ``seeds`` of ``task`` (no cache: training data is regenerated, not stored)."""
    rgb, depth, valid = [], [], []
    for seed in tqdm(seeds, desc=desc, unit="stream", leave=False):
        s = make_stream(task, seed, length, use_cache=False)
        rgb.append(s.rgb)
        depth.append(s.depth)
        valid.append(s.valid)
    return Dataset(np.concatenate(rgb), np.concatenate(depth), np.concatenate(valid))


def _lr_at(step: int, cfg: PretrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, p)))


def _batch(data: Dataset, step: int, cfg: PretrainConfig) -> tuple[torch.Tensor, ...]:
    rng = np.random.default_rng([cfg.seed, step, 7])
    idx = rng.choice(len(data.rgb), size=cfg.batch, replace=False)
    x = to_tensor(data.rgb[idx])  # [B, 3, H, W]
    gt = torch.from_numpy(data.depth[idx])[:, None]  # [B, 1, H, W]
    valid = torch.from_numpy(data.valid[idx])[:, None]
    flip = torch.from_numpy(rng.random(cfg.batch) < 0.5)
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    gt = torch.where(flip[:, None, None, None], gt.flip(-1), gt)
    valid = torch.where(flip[:, None, None, None], valid.flip(-1), valid)
    gain = torch.from_numpy(1.0 + cfg.jitter * rng.uniform(-1, 1, (cfg.batch, 1, 1, 1))).float()
    contrast = torch.from_numpy(1.0 + cfg.jitter * rng.uniform(-1, 1, (cfg.batch, 1, 1, 1))).float()
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * contrast + mean * gain).clamp(0.0, 1.0)
    return x, gt, valid


def train_step(
    model: UT3Net,
    x: torch.Tensor,
    gt: torch.Tensor,
    valid: torch.Tensor,
    mask: torch.Tensor,
    cfg: PretrainConfig,
) -> tuple[torch.Tensor, float, float]:
    """Joint loss on one batch; returns (loss, depth loss, uss loss)."""
    mc = model.config
    # BatchNorm sees the clean and the masked halves separately (two encoder calls), so that the
    # masked copies do not shift the statistics the depth head relies on.
    feats = model.encode(x)
    depth = model.predict_depth(feats).depth
    feats_m = model.encode(apply_mask(x, mask))
    rec = model.reconstruct(feats_m)
    target = patch_normalize(x, mc.norm_patch) if mc.norm_pix else x
    l_depth = log_l1_loss(depth, gt, valid)
    l_uss = uss_loss(rec.mu, rec.sigma, target, mask)
    loss = cfg.lambda_depth * l_depth + cfg.lambda_uss * l_uss
    return loss, l_depth.item(), l_uss.item()


@torch.no_grad()
def evaluate_depth(model: UT3Net, data: Dataset, batch: int = 50) -> dict[str, float]:
    """Mean per-frame depth metrics (monodepth2's seven) of ``model`` on ``data``."""
    model.eval()
    rows = []
    for a in range(0, len(data.rgb), batch):
        x = to_tensor(data.rgb[a : a + batch])
        pred = model(x).depth[:, 0].numpy()
        rows.append(batch_errors(data.depth[a : a + batch], pred, data.valid[a : a + batch]))
    m = np.nanmean(np.concatenate(rows), axis=0)
    names = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    return {n: float(v) for n, v in zip(names, m, strict=True)}


def source_calibration(
    model: DepthModel, cfg: PretrainConfig, progress: bool = True
) -> Calibration:
    """The entropy calibration of ``model`` on the held-out ``cfg.task`` calibration streams."""
    return stream_calibration(
        model, cfg.task, calibration_seeds(cfg), cfg.calibration_length, progress
    )


def _calibration_manifest(calibration: Calibration) -> dict[str, Any]:
    return {
        "entropy_mean": calibration.mean.tolist(),
        "entropy_std": calibration.std.tolist(),
        "n_frames": len(calibration.sorted_mean),
    }


def recalibrate(
    cfg: PretrainConfig, path: str | Path = SOURCE_CHECKPOINT, progress: bool = True
) -> dict[str, Any]:
    """Redo only the calibration phase of :func:`pretrain` on an existing checkpoint.

    The weights stay bitwise the same (so do tables, which are keyed to them); the checkpoint
    file, its sha256 and its manifest's calibration entries change. Returns the manifest.
    """
    path = Path(path)
    source = load_checkpoint(path)
    assert isinstance(source.model, UT3Net)  # load_checkpoint builds the reference network
    manifest = read_json(manifest_path(path))
    calibration = source_calibration(source.model, cfg, progress)
    manifest["calibration"] = _calibration_manifest(calibration)
    manifest.setdefault("data", {})["calibration_seeds"] = calibration_seeds(cfg)
    manifest["data"]["calibration_length"] = cfg.calibration_length
    for name in ("n_calibration_streams", "calibration_length"):
        manifest.setdefault("pretrain_config", {})[name] = getattr(cfg, name)
    manifest.pop("file", None)
    manifest.pop("sha256", None)
    return save_checkpoint(path, source.model, calibration, manifest)


WORK_MARK = ".ut3-gym-pretrain"
"""The file that marks a work folder as pretrain's own: only there is a state file removed."""


def check_work(cfg: PretrainConfig, work: Path) -> None:
    """Before any work: the training frames fit in memory (:data:`BOUNDS` ``stream_pixels``)
    and ``work`` is pretrain's own folder or none yet (a user's ``<out>.work/state.pt`` had been
    removed as an unreadable state)."""
    spec = get_task(cfg.task)
    check_stream_pixels(
        cfg.n_streams * cfg.stream_length, spec.height, spec.width, "pretrain's training frames"
    )
    if os.path.lexists(work) and not work.is_dir():
        raise NotADirectoryError(
            f"{work} is {path_kind(work)}; pretrain keeps its resumable state in a folder of "
            "that name: move it or give another --out"
        )
    if work.is_dir() and any(work.iterdir()) and not (work / WORK_MARK).is_file():
        raise FileExistsError(
            f"{work} holds files and is no folder pretrain made (it has no {WORK_MARK}); "
            "pretrain keeps its resumable state there: move it or give another --out"
        )


def _resume_state(state_path: Path, cfg: PretrainConfig) -> dict[str, Any] | None:
    """The saved state of an interrupted run of ``cfg``, or ``None`` (no state, another config,
    or a truncated or corrupted file — which is removed, with a warning naming it, so the run
    starts over instead of failing the same way on every rerun)."""
    if not state_path.is_file():
        return None
    try:
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        if state.get("cfg") != json.dumps(asdict(cfg), sort_keys=True):
            return None
        missing = {"model", "opt", "step", "history"} - set(state)
        if missing:
            raise KeyError(f"no {sorted(missing)}")
        return dict(state)
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        warnings.warn(
            f"pretraining state {state_path} is unreadable ({first}); removed, starting over",
            stacklevel=2,
        )
        state_path.unlink(missing_ok=True)
        return None


def pretrain(
    cfg: PretrainConfig,
    out: str | Path = SOURCE_CHECKPOINT,
    work_dir: str | Path | None = None,
    model_config: ModelConfig | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train the source model, calibrate it on held-out Clear streams, write checkpoint + manifest.

    Args:
        cfg: the run's hyper-parameters.
        out: checkpoint path (``.pt``); the manifest goes next to it (``.json``).
        work_dir: where resumable state is kept (default: ``<out>.work/``); removed on success.
        model_config: the architecture (default :class:`ModelConfig`).
        progress: show progress bars.

    Returns:
        The manifest.
    """
    calibration_seeds(cfg)  # training and calibration streams fit the split: before any work
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    work = Path(work_dir) if work_dir is not None else out.with_suffix(".work")
    check_work(cfg, work)  # made, and marked, when the first state is saved
    spec = get_task(cfg.task)
    if spec.shift != "none":
        raise ValueError(
            f"pretraining uses an unshifted task; {cfg.task!r} has shift {spec.shift!r}"
        )
    train_seeds = list(spec.seeds.train[: cfg.n_streams])
    val_seeds = list(spec.seeds.val[: cfg.n_val_streams])
    t0 = time.perf_counter()
    data = load_frames(cfg.task, train_seeds, cfg.stream_length, "render train")
    val = [make_stream(cfg.task, s, use_cache=False) for s in val_seeds]
    val_data = Dataset(
        np.concatenate([s.rgb for s in val]),
        np.concatenate([s.depth for s in val]),
        np.concatenate([s.valid for s in val]),
    )
    torch.manual_seed(cfg.seed)
    model = UT3Net(model_config or ModelConfig())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    state_path = work / "state.pt"
    start, history = 0, []
    state = _resume_state(state_path, cfg)
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        start = int(state["step"])
        history = [tuple(h) for h in state["history"].tolist()]
    H, W = data.rgb.shape[1:3]
    mc = model.config
    bar = tqdm(
        range(start, cfg.steps),
        desc="pretrain",
        initial=start,
        total=cfg.steps,
        disable=not progress,
        unit="step",
    )
    for step in bar:
        model.train()
        for group in opt.param_groups:
            group["lr"] = _lr_at(step, cfg)
        x, gt, valid = _batch(data, step, cfg)
        g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
        mask = random_patch_mask(cfg.batch, H, W, mc.mask_ratio, mc.mask_patch, g)
        loss, l_depth, l_uss = train_step(model, x, gt, valid, mask, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append((step, l_depth, l_uss))
        if step % 10 == 0:
            bar.set_postfix(depth=f"{l_depth:.3f}", uss=f"{l_uss:.3f}")
        if (step + 1) % cfg.save_every == 0 and step + 1 < cfg.steps:
            work.mkdir(parents=True, exist_ok=True)  # a run that fails first leaves no folder
            (work / WORK_MARK).touch()
            tmp = state_path.with_suffix(".tmp")
            torch.save(
                {
                    "cfg": json.dumps(asdict(cfg), sort_keys=True),
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "step": step + 1,
                    "history": torch.tensor(history, dtype=torch.float64),
                },
                tmp,
            )
            tmp.replace(state_path)
    model.eval()
    metrics = evaluate_depth(model, val_data)
    calibration = source_calibration(model, cfg, progress)
    hist = np.array(history, dtype=np.float64)
    window = max(1, min(50, len(hist) // 4))
    first, last = hist[:window], hist[-window:]
    manifest = {
        "kind": CHECKPOINT_KIND,
        "rebuild": f"ut3-gym pretrain --out {shlex.quote(out.name)}"
        + ("" if cfg == PretrainConfig() else " (non-default config, see pretrain_config)"),
        "package_version": __version__,
        "world_version": WORLD_VERSION,
        "model_config": mc.to_dict(),
        "pretrain_config": asdict(cfg),
        "parameters": count_parameters(model),
        "data": {
            "task": cfg.task,
            "train_seeds": train_seeds,
            "stream_length": cfg.stream_length,
            "val_seeds": val_seeds,
            "calibration_seeds": calibration_seeds(cfg),
            "calibration_length": cfg.calibration_length,
        },
        "val_metrics": metrics,
        "loss_first": {"depth": float(first[:, 1].mean()), "uss": float(first[:, 2].mean())},
        "loss_last": {"depth": float(last[:, 1].mean()), "uss": float(last[:, 2].mean())},
        "loss_window": window,
        "calibration": _calibration_manifest(calibration),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    manifest = save_checkpoint(out, model, calibration, manifest)
    state_path.unlink(missing_ok=True)
    (work / WORK_MARK).unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # keep a work dir that holds other files
        work.rmdir()
    return manifest
