# Test study: one tiny synthetic specimen, one interval, one side (seconds to simulate).
# Used by the tests: `snakemake --configfile config/test.yaml`.
specimens: config/specimens_test.tsv
intervals: [complete]
sides: [L]
ct:
  series_uid: null
simulate:
  preset: tiny
figures:
  window: [400, 2000]
  montage_frames: 6
