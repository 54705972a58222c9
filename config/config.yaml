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

# Reading CT input (real specimens).
ct:
  # When a pCT folder holds more than one DICOM series, the SeriesInstanceUID to use;
  # null refuses such a folder and lists the series it found.
  series_uid: null

# Synthetic specimens (`vict simulate`).
simulate:
  # Size preset of rows that leave `preset` empty: default (0.5 mm CT, 320x240 video)
  # or tiny (1 mm CT, 240x180 video; seconds, for tests).
  preset: default

# Frames stage: which video frames reconstruction uses.
frames:
  # Keep every n-th frame of the video (1 = all).
  every_n: 1
  # Working width in pixels; frames are downscaled to it (never upscaled), e.g. 1920x1080 endoscope video.
  working_width: 320
  # Drop a frame whose sharpness (variance of the Laplacian) is below this fraction of the video's median.
  blur_rel_threshold: 0.35
  # Fewest frames to keep; fewer stops the stage with a clear error.
  min_frames: 8

# Structure from motion (COLMAP through pycolmap, SIFT on the CPU).
sfm:
  # sequential (video: each frame with its neighbours) or exhaustive (every pair; slow).
  matching: sequential
  # Fewest registered frames, as a fraction of the kept frames, before the stage fails.
  min_registered_fraction: 0.5

# Figures of each specimen's data (results/figures/<specimen>/).
figures:
  # HU window of CT slices in the figures: [level, width]; bone window suits sinus CT.
  window: [400, 2000]
  # Number of video frames in each video's montage.
  montage_frames: 12
