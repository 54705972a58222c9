# vict study configuration. Validated against config/schemas/config.schema.yaml,
# which also holds the defaults of keys left out here.

# The specimen sheet: one row per specimen (see config/schemas/specimens.schema.yaml).
# Adding a cadaver is adding a row; synthetic rows are made by `vict simulate`.
specimens: config/specimens.tsv

# Post-operative intervals to reconstruct, update and evaluate, in surgical order.
# A row of the sheet may narrow this with its own `intervals` column.
intervals: [maxillary, ethmoid, complete]

# Sides of the head, each with its own video, reconstruction and metrics.
# A row of the sheet may narrow this with its own `sides` column.
sides: [L, R]

# Synthetic specimens (`vict simulate`).
simulate:
  # Size preset of rows that leave `preset` empty: default (0.5 mm CT, 960x540 video)
  # or tiny (1 mm CT, 320x180 video; seconds, for tests).
  preset: default
  # Video appearance: realistic (round field stop, sparse vessels, auto-exposure, motion
  # blur, noise; calibrated against real sinus endoscopy) or textured (the earlier dense,
  # full-frame texture, far easier for SIFT than real video).
  look: realistic

# Frames stage: which video frames reconstruction uses.
frames:
  # Keep every n-th frame of the video (1 = all).
  every_n: 1
  # Working width in pixels; frames are downscaled to it (never upscaled). auto = the source's width
  # up to 640 (a 1080p endoscope video is worked at 640x360: optical-flow SfM on real sinus video
  # was 1-2% of the path off at 640 px, 3.5% at 480; SIFT at 320 registered 7 of 92 frames).
  working_width: auto
  # Drop a frame whose sharpness (variance of the Laplacian) is below this fraction of the video's median.
  blur_rel_threshold: 0.35
  # Fewest frames to keep; fewer stops the stage with a clear error.
  min_frames: 8

# Structure from motion (COLMAP through pycolmap; vict.recon.sfm.SfmConfig). Keys left null take
# SfmConfig's value, which `vict sfm` uses too.
sfm:
  # flow: corners followed by optical flow on contrast-equalised frames, imported into COLMAP as
  # matches (works on real, low-texture mucosa: 381/381 real frames); sift: COLMAP's own SIFT
  # (needs textured tissue: 110/381 on the same frames).
  features: flow
  # sift only: sequential (video: each frame with its neighbours) or exhaustive (every pair; slow).
  matching: sequential
  # Fewest registered frames, as a fraction of the kept frames, before the stage fails.
  min_registered_fraction: 0.5
  # flow only: corners tracked a frame, and the frame gaps matched through shared tracks.
  max_features: null
  pair_gaps: null
  # Incremental mapper runs (seeds 0, 1, ...) and whether COLMAP's global mapper runs too; the
  # incremental model whose relative rotations agree best with the verified frame pairs is kept, unless
  # the global model (restricted to frames an incremental run registered) agrees better by over 0.2
  # degrees. With one seed (COLMAP's plain pipeline) 12 of the 24 realistic videos gave models over 5
  # degrees off (`python bench/bench_sfm_study.py`); with the global mapper beside the three seeds the
  # mean rotation error of the 24 fell from 5.44 to 2.16 degrees (2026-12-21). null: SfmConfig's value
  # (2 seeds, global on).
  mapper_seeds: null
  global_mapper: null
  # flow only: each frame divided by its local mean (Gaussian sigma in pixels of the frames) before
  # tracking, so that the tip light's shading, which moves with the scope, does not drag the flow; 0 =
  # off. null: SfmConfig's value (15). Off, the drag bent 8 of the 24 realistic videos' trajectories by
  # 9-34 degrees (2026-12-20 run).
  flatten_sigma_px: null
  # flow only: re-align every tracked point against its track's first patch each frame and end the
  # track where that fails, so that the flow's frame-to-frame errors do not add up. null: SfmConfig's
  # value (on).
  anchor: null
  # Scale in pixels of the Cauchy loss of a last global bundle adjustment of the kept model, which the
  # tracks that slid over the tissue cannot pull (the mappers' own adjustments use a squared loss); 0 =
  # none. null: SfmConfig's value (0.25 px; over the study's 24 models the mean rotation error fell from
  # 1.25 to 0.89 degrees and the sparse points' depth error from 7.1% to 6.0%, run 11, 2026-12-22).
  final_ba_loss_px: null

# NeRF stage: hash-grid NeRF with virtual-stereo depth supervision (vict.recon.nerf_stage.NerfConfig).
# Keys left null take the preset's value.
nerf:
  # default (the study) or tiny (a short run for tests).
  preset: default
  # auto = CUDA when torch sees a GPU, else the CPU; or cpu / cuda.
  device: auto
  # Seed of initialisation, ray batches and sample jitter (same seed, same result on the CPU).
  seed: 0
  # Training iterations of the colour-only round 0, and of each depth-supervised round.
  iterations: null
  iterations_refine: null
  # Most rounds (round 0 included), and the median relative depth change that stops them earlier.
  max_rounds: null
  tol: null
  # Weight of the stereo depth term in L = L_img + lambda_d L_depth.
  lambda_d: null
  # Stereo baseline of the first stereo round, as a fraction of the median scene depth.
  baseline_fraction: null
  # Width of the final depth maps' render; null: the training width (80). 160 renders the same field's depth
  # at 160 x 90: 1.5-2.5% lower depth error and 1-2 points more surface within 1 mm on 3 study cases, for
  # 48-61 s more a case on one CPU core (cheap on a GPU). Not the default: the study would pass 60 minutes.
  depth_render_width: null

# Fusion of the final depth maps (TSDF, Open3D VoxelBlockGrid).
fuse:
  # TSDF voxel in the reconstruction's units; null = 1/150 of the scene's extent.
  voxel_size: null
  # Depth beyond which the depth maps' pixels are not fused, in the reconstruction's units; null = no limit.
  depth_max: null
  # Connected components with fewer faces than this fraction of all are dropped; 0 keeps every one. The
  # update's rays pass through a dropped piece: with 0.05 they carved a turbinate that was a piece of its
  # own in the cameras' view (true surface of synth01 maxillary L: removal precision 0.25, 0.48 with 0).
  min_component_fraction: 0.0
  # Connected components of the mesh to keep, largest first; null keeps every component above
  # min_component_fraction. Keeping only the largest dropped a third of a truth surface's faces, and the
  # update's rays then ran through the holes.
  keep_components: null

# Landmarks on synthetic reconstructions (rule place_landmarks plays the person clicking them in Slicer).
place_landmarks:
  # Placement noise, mm (isotropic Gaussian), before snapping to the reconstructed surface.
  noise_mm: 0.5
  # A landmark is clicked only where the reconstructed surface passes within this distance (mm) of it.
  max_snap_mm: 3.0

# Registration of each reconstruction to the pCT.
register:
  # similarity (COLMAP has no scale) or rigid (metric reconstructions).
  mode: similarity
  # Refinement after the landmarks, against the pCT's air/tissue surface: robust (the default; anchored by
  # the landmarks, which keep a fifth of the weight; seven starts about the clicks, the best surface fit
  # kept; Cauchy kernel, pairs over 3 mm dropped; refused when it moves a clicked landmark over 2 mm); icp (similarity ICP at each icp_max_distance_mm in turn, then
  # point-to-plane); or none. icp_near_factor: only the mesh vertices within this factor x the median
  # vertex-to-camera distance take part (null: all). On the 2026-12-19 study's reconstructions the true TRE
  # was 1.59 mm with the landmarks alone, 1.46 robust (better in 7 of 9 cases) and 2.13 with icp, which
  # drifts; on 2026-12-20's run 2, 4.61 / 4.38 (12 of 17) / 4.66 (`python bench/bench_registration.py`). `vict register` does the same (its --refine auto: robust
  # when given --pct).
  refine: robust
  icp_max_distance_mm: [2.0, 1.0]
  icp_near_factor: 1.5
  # A data specimen's case without landmarks_rec_<interval>_<side>.fcsv (or .mrk.json): false stops that case
  # after its reconstruction and writes results/recon/<specimen>/<interval>_<side>/landmarks_rec_template.mrk.json
  # to place in 3D Slicer (data/README.md); true registers it without landmarks (global features + ICP), checked
  # against the pCT and refused when the check fails. Landmark-free registration was 20 mm off on a test
  # specimen whose fit looked fine (ICP fitness 0.86), so it runs only when asked for.
  automatic: false

# The viCT update (docs/design.md §6): M_viCT = M_pCT AND NOT M_rec.
update:
  # occlusion: from every camera along its pixel rays to the surface it sees; paper: the paper's rays from one
  # camera origin to every mesh vertex, which cross structures between them (on a truth surface of the tiny
  # specimen: DSC 0.97 occlusion, 0.94-0.95 paper, 0.96 static pCT).
  mode: occlusion
  # sequential: each interval updates the previous interval's viCT; from_pct: every interval updates the pCT.
  chain: sequential
  # Tissue threshold tau of M_pCT = [I_pCT > tau], HU.
  tau_hu: -300
  # Ray sampling step as a fraction of the smallest voxel spacing (finer than a voxel).
  step_fraction: 0.5
  # Morphology of M_rec, mm: dilation radius, closing radius, and whether holes are filled. No dilation by
  # default: on synth01 complete (sparse-supervised NeRF, true registration) 0.5 mm of dilation gave DSC
  # 0.955/0.958 (L/R) against 0.962/0.963 without; it only carves past the reconstructed surface.
  dilation_mm: 0.0
  closing_mm: 1.0
  fill_holes: true
  # Occlusion mode: cameras used per side (evenly spread) and the grid of pixel rays cast from each.
  occlusion_max_cameras: 32
  occlusion_pixels: [64, 48]
  # Confidence of the carving (occlusion mode). min_views: a voxel is carved only where the free space of
  # this many cameras crosses it; margin_rel: rays stop this fraction of their length short of the surface.
  # The free space is what each camera's NeRF depth map saw (the registration records the maps in
  # registered_cameras.json); unchecked, the rays carve through walls where the depth overshoots. On run 17's
  # reconstructions (bench/bench_update_variants.py) 6 views and no margin give removal precision 0.91,
  # recall 0.48, removal DSC 0.62, false air deeper than 0.5 mm 0.035 mL a side; 8 views / 0.05 0.97, 0.37,
  # 0.52; the rays cast on the fused mesh (the study before 2026-12-25) 0.88, 0.42, 0.55 and 0.038 mL
  # (vict.update.UpdateConfig). A camera counts where one of its occlusion_pixels rays samples the voxel, so
  # change the two together (128 x 96 rays with 6 views: precision 0.46).
  min_views: 6
  margin_rel: 0.0
  # Where each camera's free space ends: depth, at its NeRF depth map's depth (the maps the registration
  # recorded); mesh, at the fused registered mesh (rays cast on it, the study before 2026-12-25).
  free_space: depth
  # Write the viCT without the pCT's patient identity (DICOM basic confidentiality profile: pseudonymous
  # patient, new study / frame-of-reference UIDs, no dates or institution), for sharing. Default: the pCT's
  # patient and study, so the viCT files in beside the pCT in a PACS or in Slicer.
  anonymize: false

# Evaluation against the interval CT, per side.
evaluate:
  # Cavity threshold: a voxel is cavity when HU <= tau.
  tau_hu: -300
  # ROI = the side's M_rec dilated by this margin, mm.
  roi_margin_mm: 3.0

# Figures of each specimen's data (results/figures/<specimen>/).
figures:
  # HU window of CT slices in the figures: [level, width]; bone window suits sinus CT.
  window: [400, 2000]
  # Number of video frames in each video's montage.
  montage_frames: 12
