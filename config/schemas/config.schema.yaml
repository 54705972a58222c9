$schema: "https://json-schema.org/draft/2020-12/schema"
description: vict study configuration (config/config.yaml)
type: object
additionalProperties: false
properties:
  specimens:
    type: string
    description: path of the specimen sheet (TSV), relative to the workflow folder
    default: config/specimens.tsv
  intervals:
    type: array
    description: post-operative intervals, in surgical order
    items: {type: string, enum: [maxillary, ethmoid, complete]}
    minItems: 1
    uniqueItems: true
    default: [maxillary, ethmoid, complete]
  sides:
    type: array
    items: {type: string, enum: [L, R]}
    minItems: 1
    uniqueItems: true
    default: [L, R]
  ct:
    type: object
    additionalProperties: false
    default: {}
    properties:
      series_uid:
        type: [string, "null"]
        description: SeriesInstanceUID to read from a folder that holds several series
        default: null
  simulate:
    type: object
    additionalProperties: false
    default: {}
    properties:
      preset:
        type: string
        enum: [default, tiny]
        default: default
  figures:
    type: object
    additionalProperties: false
    default: {}
    properties:
      window:
        type: array
        items: {type: number}
        minItems: 2
        maxItems: 2
        default: [400, 2000]
      montage_frames:
        type: integer
        minimum: 1
        maximum: 64
        default: 12
required: [specimens]
