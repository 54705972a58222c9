"""What every part of the NeRF shares: torch's ``nn.Module`` as a base class and the device choice.

torch is imported when a part of :mod:`vict.recon.nerf` is (the classes derive from its ``nn.Module``),
never by ``vict``'s other modules at import time: the CLI starts without it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vict.errors import VictError

if TYPE_CHECKING:
    import torch

__all__ = ["module_base", "resolve_device", "fill_untrained_frames"]


def module_base():
    """``torch.nn.Module``, imported when a part that derives from it is."""
    import torch

    return torch.nn.Module


def resolve_device(device: str) -> "torch.device":
    """``"auto"`` -> CUDA when available, else CPU; ``"cpu"`` / ``"cuda"`` as given."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise VictError("NeRF device 'cuda' requested but torch sees no CUDA device; use device='auto' or 'cpu'")
    return torch.device(device)


def fill_untrained_frames(values: np.ndarray, trained: np.ndarray) -> np.ndarray:
    """Per-frame ``values`` [N] or [N, k] with the frames not ``trained`` (bool [N]) interpolated linearly
    between their trained neighbours in frame order (held-out frames learn nothing, and the scope's
    exposure and pose change smoothly); zeros when no frame is trained."""
    values = np.asarray(values, np.float64)
    idx = np.flatnonzero(trained)
    if len(idx) == 0:
        return np.zeros_like(values)
    frames = np.arange(len(values))
    cols = values.reshape(len(values), -1)
    return np.stack([np.interp(frames, idx, c[idx]) for c in cols.T], 1).reshape(values.shape)
