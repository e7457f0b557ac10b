"""Checkpoint I/O: the source weights, their config and calibration, and a manifest.

A checkpoint is one ``.pt`` file holding only tensors and plain containers, so it loads with
``torch.load(weights_only=True)``; next to it a ``.json`` manifest records how it was made
(config, data seeds, code version, metrics) and the file's sha256. The shipped checkpoint lives
in ``ut3_gym/model/assets/`` and is rebuilt by ``ut3-gym pretrain``.
"""

from __future__ import annotations

import copy
import hashlib
import json
import shlex
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import torch

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write, read_json, sha256_file
from ut3_gym._internal.manifest import manifest_path, read_manifest, write_manifest
from ut3_gym._internal.paths import ASSETS, user_path
from ut3_gym._internal.schema import FileManifest, SchemaError, check_frame_size, validate
from ut3_gym.model.calibration import Calibration
from ut3_gym.model.config import ModelConfig
from ut3_gym.model.network import UT3Net
from ut3_gym.model.protocol import DepthModel, ModelSettings, check_model

SOURCE_CHECKPOINT = ASSETS / "source.pt"
REBUILD = "ut3-gym pretrain"
"""The command that rebuilds the shipped checkpoint."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupted or does not match its manifest."""


def _non_finite(state: dict[str, Any]) -> list[str]:
    """The names of ``state``'s floating-point tensors that hold a NaN or an infinity."""
    return [k for k, v in state.items() if v.is_floating_point() and not bool(v.isfinite().all())]


@checked
def save_checkpoint(
    path: str | Path,
    model: UT3Net,
    calibration: Calibration,
    manifest: dict[str, Any],
) -> dict[str, Any]:
    """Write ``path`` (.pt) and its manifest (.json) atomically; returns the manifest.

    ``manifest`` is plain JSON (no NaN); an existing ``path`` or ``.json`` is replaced only
    when it is a checkpoint (:func:`_own_checkpoint`: its manifest, with a sha256, names the
    file or is of :data:`CHECKPOINT_KIND`): a user's file there is a ``FileExistsError``."""
    path = Path(path)
    if path.suffix != ".pt":
        raise ValueError(f"save_checkpoint: {path} must end in .pt (its manifest is the .json)")
    try:
        json.dumps(manifest, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"save_checkpoint: manifest is not plain JSON ({err})") from None
    sib = manifest_path(path)
    if (path.exists() or sib.exists()) and not _own_checkpoint(path):
        raise FileExistsError(
            f"save_checkpoint: {path if path.exists() else sib} exists and is no checkpoint "
            "this project wrote (no manifest naming it): choose another path"
        )
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if bad := _non_finite(state):
        raise ValueError(f"save_checkpoint: the weights {bad[:3]} are not finite")
    payload = {
        "config": model.config.to_dict(),
        "state_dict": state,
        "calibration": calibration.to_tensors(),
    }
    atomic_write(path, lambda f: torch.save(payload, f))
    return write_manifest(path, {**manifest, "file": path.name})


CHECKPOINT_KIND = "ut3-gym source checkpoint"
"""The ``kind`` of a source checkpoint's manifest (``ut3-gym pretrain`` writes it)."""


def _own_checkpoint(path: Path) -> bool:
    """Whether ``path``'s manifest is a checkpoint's (a dict with a sha256 that names ``path``
    or is of :data:`CHECKPOINT_KIND`), and ``path`` is a file or absent. Never raises."""
    try:
        m = read_json(manifest_path(path))
    except (OSError, ValueError):
        return False
    named = (
        isinstance(m, dict)
        and "sha256" in m
        and (m.get("file") == path.name or m.get("kind") == CHECKPOINT_KIND)
    )
    return named and (path.is_file() or not path.exists())


@dataclass(frozen=True)
class SourceModel:
    """A loaded checkpoint: the network in eval mode, its calibration and identity."""

    model: DepthModel
    """The network (:class:`UT3Net` for a shipped checkpoint; any :class:`DepthModel`)."""
    calibration: Calibration
    sha256: str
    """sha256 of the checkpoint file (weights and calibration): traces are keyed to it. For a
    model wrapped by :func:`source_from_model`, a hash of its weights digest and calibration."""
    path: Path | None
    """The checkpoint file; ``None`` for a wrapped in-memory model."""
    weights_sha256: str
    """sha256 of the architecture and weights alone (:func:`weights_digest`): tables are keyed
    to it, since their cells hold raw entropy statistics that the calibration does not touch."""
    size: tuple[int, int] | None = None
    """[px] (height, width) :func:`source_from_model` checked the network at (an env of frames
    of another size refuses it); ``None`` for a checkpoint's :class:`UT3Net` (any multiple of
    its stride)."""

    @property
    def config(self) -> ModelSettings:
        return self.model.config

    def check_size(self, height: int, width: int, what: str) -> None:
        """Refuse frames of ``height`` × ``width`` px other than the size the network was
        checked at (:attr:`size`), naming ``what`` plays them and the call that fits."""
        if self.size is not None and self.size != (height, width):
            raise ValueError(
                f"the source network was checked at {self.size[0]}×{self.size[1]} px; {what} "
                f"are {height}×{width}: wrap it with source_from_model(..., height={height}, "
                f"width={width})"
            )


def weights_digest(model: DepthModel) -> str:
    """sha256 over the model's class, its config and every state-dict tensor (name, dtype,
    shape, bytes)."""
    arch = {"class": f"{type(model).__module__}.{type(model).__qualname__}"}
    arch.update(model.config.to_dict())
    h = hashlib.sha256(json.dumps(arch, sort_keys=True).encode())
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


@checked
def load_checkpoint(path: str | Path | None = None) -> SourceModel:
    """Load a checkpoint (default: the shipped source checkpoint) with ``weights_only=True``.

    Raises:
        CheckpointError: naming the file and the command that rebuilds it, when the file is
            missing, unreadable, has no manifest (or one without ``sha256``), or its sha256
            differs from its manifest.
    """
    path = user_path(path, "checkpoint") if path is not None else SOURCE_CHECKPOINT
    if path.is_symlink() and not path.exists():  # a dangling link or a loop: never rebuilt onto
        raise CheckpointError(f"checkpoint {path} is a link that leads to no file")
    # Suggest a rebuild only onto a checkpoint's own name, never onto some other file.
    ours = path.suffix == ".pt"
    hint = (
        f"rebuild it with `{REBUILD} --out {shlex.quote(str(path))}`"
        if ours
        else "name a checkpoint (*.pt)"
    )
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a folder; name the checkpoint file in it")
    if path.exists() and not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a regular file; {hint}")
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist; {hint}")
    digest = sha256_file(path)
    mpath = manifest_path(path)
    manifest = read_manifest(path, CheckpointError, hint)
    try:
        expected = validate(FileManifest, manifest, f"manifest {mpath}").sha256
    except SchemaError as err:
        raise CheckpointError(f"{err} (it records no sha256 of {path.name}); {hint}") from None
    if expected != digest:
        raise CheckpointError(
            f"checkpoint {path} is corrupted or was replaced: its sha256 {digest[:12]}… "
            f"does not match the manifest's {expected[:12]}…; {hint}"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        config = ModelConfig.from_dict(payload["config"])
        model = UT3Net(config)
        model.load_state_dict(payload["state_dict"])
        if bad := _non_finite(payload["state_dict"]):  # a NaN network had loaded
            raise ValueError(f"{path}: the weights {bad[:3]} are not finite")
        calibration = Calibration.from_tensors(payload["calibration"])
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"checkpoint {path} cannot be read ({first}); {hint}") from err
    model.eval()
    return SourceModel(
        model=model,
        calibration=calibration,
        sha256=digest,
        path=path,
        weights_sha256=weights_digest(model),
    )


@checked
def source_from_model(
    model: DepthModel,
    calibration: Calibration | None = None,
    height: int = 64,
    width: int = 224,
) -> SourceModel:
    """Wrap your own trained network as the source model of envs, TTT and tables.

    Args:
        model: any :class:`~ut3_gym.model.protocol.DepthModel` (checked by
            :func:`~ut3_gym.model.protocol.check_model` at ``height`` × ``width``).
        calibration: its entropy calibration; ``None`` computes it the way ``ut3-gym pretrain``
            does, on 40 held-out ``Clear`` streams (~15 s on 2 cores for the reference network).

    Returns:
        A :class:`SourceModel` for ``gym.make(..., source=...)``,
        :class:`~ut3_gym.ttt.engine.TTTEngine` and :func:`~ut3_gym.replay.tabulate.compute_table`;
        tables are keyed to its weights digest. It holds a copy of ``model`` as it is now: a
        later change to ``model`` does not reach it (its tables hold these weights' values).
        Envs of frames of another size than ``height`` × ``width`` refuse it.
    """
    height, width = check_frame_size(height, width, "source_from_model")
    check_model(model, height, width)
    try:
        model = copy.deepcopy(model)  # the weights its digest and tables are keyed to, kept
    except Exception as err:  # an attribute that cannot be copied (a lock, a file)
        raise TypeError(
            f"source_from_model: {type(model).__name__} cannot be copied ({err}); the source "
            "keeps a copy of the network: keep locks, files and threads out of it"
        ) from None
    model.eval()
    if calibration is None:
        from ut3_gym.model.calibration import stream_calibration
        from ut3_gym.model.pretrain_config import PretrainConfig, calibration_seeds

        cfg = PretrainConfig()
        seeds = calibration_seeds(cfg)
        calibration = stream_calibration(model, cfg.task, seeds, cfg.calibration_length)
    digest = weights_digest(model)
    h = hashlib.sha256(digest.encode())
    for name, tensor in sorted(calibration.to_tensors().items()):
        h.update(name.encode())
        h.update(tensor.numpy().tobytes())
    return SourceModel(
        model=model,
        calibration=calibration,
        sha256=h.hexdigest(),
        path=None,
        weights_sha256=digest,
        size=(height, width),
    )


@cache
def _cached(path: str, digest_hint: float) -> SourceModel:
    return load_checkpoint(path)


@checked
def source_model(path: str | Path | None = None) -> SourceModel:
    """The checkpoint at ``path`` (default: shipped), loaded once per process and shared.

    Callers must not modify the returned weights in place; TTT works on copies.
    """
    p = user_path(path, "checkpoint") if path is not None else SOURCE_CHECKPOINT
    mtime = p.stat().st_mtime if p.is_file() else 0.0
    return _cached(str(p), mtime)
