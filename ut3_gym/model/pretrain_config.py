"""Settings of a pretraining run and the choice of its held-out calibration streams (data only:
:mod:`ut3_gym.model.checkpoint` reads them without importing the trainer)."""

from __future__ import annotations

from dataclasses import dataclass

from ut3_gym.tasks import get_task


@dataclass(frozen=True)
class PretrainConfig:
    """Hyper-parameters of a pretraining run."""

    seed: int = 0
    """Seed of initialization, batches, augmentation and masks."""
    task: str = "Clear"
    """Source task; its first train seeds feed training, its last ones the calibration."""
    n_streams: int = 160
    """Training streams (the first ``n_streams`` train seeds of the task)."""
    stream_length: int = 40
    """[frames] Length of each training stream."""
    n_val_streams: int = 4
    """Validation streams (first val seeds) for the depth metrics of the manifest."""
    n_calibration_streams: int = 40
    """Streams of the entropy calibration (the *last* train seeds of the task: held out from
    training). 40 scenes, not 4: frame entropy varies more between scenes than within one, and
    4 val scenes put τ_0.99 below 7.5 % of the Clear test frames (40: 2.5 %)."""
    calibration_length: int = 40
    """[frames] Length of each calibration stream."""
    steps: int = 6000
    """Optimizer steps."""
    batch: int = 16
    """Frames per batch."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, cosine decay)."""
    warmup: int = 150
    """[steps] Warm-up length."""
    weight_decay: float = 1e-4
    lambda_depth: float = 1.0
    """λ_T: weight of the log-L1 depth loss."""
    lambda_uss: float = 0.5
    """λ_uSS: weight of the uncertainty-aware reconstruction loss."""
    jitter: float = 0.1
    """Brightness/contrast jitter amplitude (relative)."""
    threads: int = 2
    """torch intra-op threads (fixed: determinism and a comparable budget)."""
    save_every: int = 250
    """[steps] Interval of resumable state saves."""


def calibration_seeds(cfg: PretrainConfig) -> list[int]:
    """The seeds of the calibration streams: the last ``n_calibration_streams`` train seeds
    (checked with the rest of what the run's sizes must agree on, before any work: a batch is
    drawn without replacement from the training frames)."""
    frames = cfg.n_streams * cfg.stream_length
    if cfg.batch > frames:
        raise ValueError(
            f"batch (--batch) = {cfg.batch} frames exceeds the {frames} training frames "
            f"(--streams {cfg.n_streams} × --stream-length {cfg.stream_length}); a batch is "
            "drawn from them without replacement: lower --batch or give more frames"
        )
    train = list(get_task(cfg.task).seeds.train)
    n = cfg.n_calibration_streams
    if not (n >= 1 and cfg.n_streams + n <= len(train)):
        raise ValueError(
            f"n_streams (--streams) = {cfg.n_streams} with n_calibration_streams = {n}: the "
            f"training and calibration streams are disjoint train streams of {cfg.task}, which "
            f"has {len(train)}; valid: n_streams ≤ {len(train) - max(n, 1)}, "
            f"n_calibration_streams in 1 … {len(train) - cfg.n_streams}"
        )
    return train[-n:]
