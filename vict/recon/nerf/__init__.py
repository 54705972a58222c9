"""A small instant-NGP style NeRF in plain PyTorch, in parts of one job each (as nerfstudio keeps
field components, fields, samplers and renderers apart):

- :mod:`~vict.recon.nerf.encodings`: the hash, frequency and spherical-harmonics encodings;
- :mod:`~vict.recon.nerf.field`: the field F(x, d) -> (sigma, c), MLPs over those encodings;
- :mod:`~vict.recon.nerf.lighting`: the endoscope's tip light and each frame's exposure gain;
- :mod:`~vict.recon.nerf.poses`: a learned correction of every camera (pose refinement);
- :mod:`~vict.recon.nerf.occupancy`: the occupancy grid, where the field has density;
- :mod:`~vict.recon.nerf.sampler`: where the samples along a ray go (empty space skipped);
- :mod:`~vict.recon.nerf.renderer`: discrete volume rendering to colour, depth and opacity;
- :mod:`~vict.recon.nerf.rays`: the world-to-cube similarity and every pixel's ray;
- :mod:`~vict.recon.nerf.trainer`: the optimisation and PSNR;
- :mod:`~vict.recon.nerf.base`: torch's module base and the device choice.

Each part's docstring holds its science. The names below are re-exported so that
``from vict.recon import nerf as N; N.HashEncoding(...)`` reads as before the split; importing
this package imports torch (the classes derive from ``torch.nn.Module``), so the rest of
``vict`` imports it only inside the functions that need it (:mod:`vict.recon.nerf_stage`).
"""

from vict.recon.nerf.base import resolve_device
from vict.recon.nerf.encodings import FrequencyEncoding, HashEncoding, sh_encoding
from vict.recon.nerf.field import NerfField
from vict.recon.nerf.lighting import Exposure, TipLight, Vignetting
from vict.recon.nerf.occupancy import OccupancyGrid, visible_cells
from vict.recon.nerf.poses import PoseCorrection, corrected_cam_from_world, so3_exp
from vict.recon.nerf.rays import RayBatch, SceneBox, camera_rays, pixel_rays
from vict.recon.nerf.renderer import RenderOutput, render_image, render_rays, volume_weights
from vict.recon.nerf.trainer import TrainResult, psnr, train_field

__all__ = ["HashEncoding", "FrequencyEncoding", "sh_encoding", "NerfField", "TipLight", "Exposure", "Vignetting",
           "PoseCorrection", "corrected_cam_from_world", "so3_exp", "OccupancyGrid", "SceneBox",
           "RenderOutput", "render_rays", "volume_weights", "RayBatch", "TrainResult", "train_field",
           "render_image", "resolve_device", "psnr", "visible_cells", "pixel_rays", "camera_rays"]
