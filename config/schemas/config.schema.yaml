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
  simulate:
    type: object
    additionalProperties: false
    default: {}
    properties:
      preset:
        type: string
        enum: [default, tiny]
        default: default
      look:
        type: string
        enum: [realistic, textured]
        default: realistic
        description: appearance of the synthetic videos (vict.simulate.endoscopy.render_video)
  frames:
    type: object
    additionalProperties: false
    default: {}
    properties:
      every_n: {type: integer, minimum: 1, default: 1}
      working_width:
        oneOf:
          - {type: integer, minimum: 32}
          - {type: string, enum: [auto]}
        default: auto
      blur_rel_threshold: {type: number, minimum: 0, maximum: 1, default: 0.35}
      min_frames: {type: integer, minimum: 3, default: 8}
  sfm:
    type: object
    additionalProperties: false
    default: {}
    properties:
      features: {type: string, enum: [flow, sift], default: flow}
      matching: {type: string, enum: [sequential, exhaustive], default: sequential}
      min_registered_fraction: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
      max_features: {type: [integer, "null"], minimum: 50, default: null}
      pair_gaps: {type: [array, "null"], items: {type: integer, minimum: 1}, minItems: 1, default: null}
      mapper_seeds: {type: [integer, "null"], minimum: 1, default: null}
      global_mapper: {type: [boolean, "null"], default: null}
      flatten_sigma_px: {type: [number, "null"], minimum: 0, default: null}
      anchor: {type: [boolean, "null"], default: null}
      final_ba_loss_px: {type: [number, "null"], minimum: 0, default: null}
  nerf:
    type: object
    additionalProperties: false
    default: {}
    properties:
      preset: {type: string, enum: [default, tiny], default: default}
      device: {type: string, enum: [auto, cpu, cuda], default: auto}
      seed: {type: integer, minimum: 0, default: 0}
      iterations: {type: [integer, "null"], minimum: 1, default: null}
      iterations_refine: {type: [integer, "null"], minimum: 0, default: null}
      max_rounds: {type: [integer, "null"], minimum: 1, default: null}
      tol: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      lambda_d: {type: [number, "null"], minimum: 0, default: null}
      baseline_fraction: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      depth_render_width: {type: [integer, "null"], minimum: 8, default: null}
  fuse:
    type: object
    additionalProperties: false
    default: {}
    properties:
      voxel_size: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      depth_max: {type: [number, "null"], exclusiveMinimum: 0, default: null}
      min_component_fraction: {type: number, minimum: 0, maximum: 1, default: 0.0}
      keep_components: {type: [integer, "null"], minimum: 1, default: null}
  place_landmarks:
    type: object
    additionalProperties: false
    default: {}
    properties:
      noise_mm: {type: number, minimum: 0, default: 0.5}
      max_snap_mm: {type: number, exclusiveMinimum: 0, default: 3.0}
  register:
    type: object
    additionalProperties: false
    default: {}
    properties:
      mode: {type: string, enum: [similarity, rigid], default: similarity}
      refine: {type: string, enum: [auto, none, robust, icp], default: robust}
      icp_max_distance_mm:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 1
        default: [2.0, 1.0]
      icp_near_factor: {type: [number, "null"], exclusiveMinimum: 0, default: 1.5}
      automatic: {type: boolean, default: false}
  update:
    type: object
    additionalProperties: false
    default: {}
    properties:
      mode: {type: string, enum: [paper, occlusion], default: occlusion}
      chain: {type: string, enum: [sequential, from_pct], default: sequential}
      tau_hu: {type: number, default: -300}
      step_fraction: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
      dilation_mm: {type: number, minimum: 0, default: 0.0}
      closing_mm: {type: number, minimum: 0, default: 1.0}
      fill_holes: {type: boolean, default: true}
      occlusion_max_cameras: {type: integer, minimum: 1, default: 32}
      occlusion_pixels:
        type: array
        items: {type: integer, minimum: 2}
        minItems: 2
        maxItems: 2
        default: [64, 48]
      min_views: {type: integer, minimum: 1, default: 6}
      margin_rel: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0.0}
      free_space: {type: string, enum: [depth, mesh], default: depth}
      anonymize: {type: boolean, default: false}
  evaluate:
    type: object
    additionalProperties: false
    default: {}
    properties:
      tau_hu: {type: number, default: -300}
      roi_margin_mm: {type: number, minimum: 0, default: 3.0}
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
