$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row of the specimen sheet (config/specimens.tsv)
type: object
additionalProperties: false
properties:
  specimen:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"
    description: unique id; letters, digits, '_' and '-' (it becomes a folder and a wildcard)
  source:
    type: string
    enum: [synthetic, data]
    description: synthetic (made by `vict simulate`) or data (files under `path`)
  seed:
    type: [integer, "null"]
    minimum: 0
    description: seed of a synthetic specimen
  path:
    type: [string, "null"]
    description: folder of a real specimen (docs/design.md §4 layout); relative paths start at the workflow folder
  preset:
    type: [string, "null"]
    enum: [default, tiny, null]
    description: size preset of a synthetic specimen; empty takes simulate.preset
  sides:
    type: [string, "null"]
    pattern: "^(L|R)(,(L|R))?$"
    description: comma-separated sides to use (empty = config `sides`)
  intervals:
    type: [string, "null"]
    pattern: "^(maxillary|ethmoid|complete)(,(maxillary|ethmoid|complete)){0,2}$"
    description: comma-separated intervals to use (empty = config `intervals`)
  pct_series:
    type: [string, "null"]
    pattern: "^[0-9]+(\\.[0-9]+)*$"
    description: SeriesInstanceUID of the pCT when its DICOM folder holds several series
  ct_maxillary_series:
    type: [string, "null"]
    pattern: "^[0-9]+(\\.[0-9]+)*$"
    description: SeriesInstanceUID of the maxillary interval CT when its folder holds several series
  ct_ethmoid_series:
    type: [string, "null"]
    pattern: "^[0-9]+(\\.[0-9]+)*$"
    description: SeriesInstanceUID of the ethmoid interval CT when its folder holds several series
  ct_complete_series:
    type: [string, "null"]
    pattern: "^[0-9]+(\\.[0-9]+)*$"
    description: SeriesInstanceUID of the complete interval CT when its folder holds several series
  notes:
    type: [string, "null"]
required: [specimen, source]
allOf:
  - if: {properties: {source: {const: synthetic}}}
    then: {required: [seed], properties: {seed: {type: integer}}}
  - if: {properties: {source: {const: data}}}
    then: {required: [path], properties: {path: {type: string}}}
