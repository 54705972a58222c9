# Test study: one tiny synthetic specimen, one interval, one side (seconds to simulate).
# Used by the tests: `snakemake --configfile config/test.yaml`.
specimens: config/specimens_test.tsv
intervals: [complete]
sides: [L]
simulate:
  preset: tiny
  # The tiny preset's look (vict/simulate/presets.py): SfM on a 40-frame 320x180 realistic video
  # registers most frames but 7.6% of the path off the truth.
  look: textured
frames:
  every_n: 1
  working_width: 320
  blur_rel_threshold: 0.35
  min_frames: 8
sfm:
  matching: sequential
  min_registered_fraction: 0.5
nerf:
  preset: tiny
  device: cpu
  seed: 0
fuse:
  voxel_size: null
  keep_components: null
place_landmarks:
  noise_mm: 0.5
register:
  mode: similarity
  refine: none
update:
  mode: occlusion
  chain: sequential
  tau_hu: -300
  step_fraction: 0.5
  dilation_mm: 0.0
  closing_mm: 1.0
  fill_holes: true
  occlusion_max_cameras: 32
  occlusion_pixels: [64, 48]
evaluate:
  tau_hu: -300
  roi_margin_mm: 3.0
figures:
  window: [400, 2000]
  montage_frames: 6
