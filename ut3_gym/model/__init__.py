"""The UT³ Y-shaped depth network, its configuration and its loss functions."""

from ut3_gym.model.config import ModelConfig
from ut3_gym.model.losses import (
    PhotoLoss,
    ScaledDepth,
    apply_mask,
    disp_to_depth,
    entropy_map,
    gaussian_nll,
    log_l1_loss,
    patch_normalize,
    random_patch_mask,
    silog_loss,
    uss_loss,
)
from ut3_gym.model.network import DepthOutput, Reconstruction, UT3Net, count_parameters
from ut3_gym.model.photometric import (
    backproject,
    photometric_error,
    photometric_loss,
    pixel_grid,
    project,
    smoothness_loss,
    ssim,
    warp,
)

__all__ = [
    "DepthOutput",
    "ModelConfig",
    "PhotoLoss",
    "Reconstruction",
    "ScaledDepth",
    "UT3Net",
    "apply_mask",
    "backproject",
    "count_parameters",
    "disp_to_depth",
    "entropy_map",
    "gaussian_nll",
    "log_l1_loss",
    "patch_normalize",
    "photometric_error",
    "photometric_loss",
    "pixel_grid",
    "project",
    "random_patch_mask",
    "silog_loss",
    "smoothness_loss",
    "ssim",
    "uss_loss",
    "warp",
]
