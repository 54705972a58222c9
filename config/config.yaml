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
  # or tiny (1 mm CT, 160x120 video; seconds, for tests).
  preset: default

# Figures of each specimen's data (results/figures/<specimen>/).
figures:
  # HU window of CT slices in the figures: [level, width]; bone window suits sinus CT.
  window: [400, 2000]
  # Number of video frames in each video's montage.
  montage_frames: 12
