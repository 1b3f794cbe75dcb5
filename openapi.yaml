openapi: 3.1.0
info:
  title: rigtransfer job service
  version: 0.1.0
  summary: Durable rig-transfer jobs over HTTP.
  description: |
    Submit a transfer job (a rigged source glTF, a target face mesh and a landmark file for
    each), follow its progress, and download the rigged result and the report.

    Everything under `/v1` needs `Authorization: Bearer <token>`. Tokens map to tenants; a
    tenant sees only its own jobs and assets, and another tenant's ids answer 404.

    Every error is an RFC 9457 `application/problem+json` body (`Problem`). Its `type` is
    `urn:rigtransfer:problem:<code>` and `code` is one of the stable codes listed in
    `Problem.code`.
  license:
    name: MIT
    identifier: MIT
servers:
  - url: http://127.0.0.1:8080
security:
  - bearer: []
tags:
  - name: jobs
  - name: assets
  - name: operations
paths:
  /v1/assets:
    post:
      tags: [assets]
      operationId: createAsset
      summary: Upload one file (the raw request body), stored content-addressed.
      description: |
        The id is `sha256:<hex>` of the bytes. Uploading the same bytes again stores nothing
        new and answers 200 with the same id. Name the asset in a job part by sending the
        part's whole content as `asset:<id>`.
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: { type: string, contentMediaType: application/octet-stream }
          model/gltf-binary:
            schema: { type: string, contentMediaType: model/gltf-binary }
          application/json:
            schema: { type: string }
          '*/*':
            schema: { type: string }
      responses:
        '201':
          description: Stored, new for this tenant.
          headers:
            Location: { $ref: '#/components/headers/Location' }
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Asset' }
        '200':
          description: This tenant had uploaded these bytes before.
          headers:
            Location: { $ref: '#/components/headers/Location' }
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Asset' }
        '401': { $ref: '#/components/responses/Problem' }
        '413': { $ref: '#/components/responses/Problem' }
        '422': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/assets/{id}:
    get:
      tags: [assets]
      operationId: getAsset
      summary: An uploaded asset.
      parameters:
        - name: id
          in: path
          required: true
          schema: { type: string, pattern: '^sha256:[0-9a-f]{64}$' }
      responses:
        '200':
          description: The asset.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Asset' }
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/jobs:
    post:
      tags: [jobs]
      operationId: createJob
      summary: Submit a transfer job.
      description: |
        Parts stream to disk under the per-part and per-request limits (413 beyond them).
        Cheap checks answer 422 at once (missing, unknown or repeated parts, options and
        landmark JSON, glTF/GLB headers); everything else is checked by the engine, and bad
        input then fails the job with the engine's message in `error`.

        With `Idempotency-Key`, a retry with the same key and the same part contents
        answers the same job (header `Idempotent-Replayed: true`); the same key with
        different contents answers 422 `idempotency_key_reused`. Contents are compared by
        SHA-256, so multipart boundaries, file names and sending an asset reference instead
        of the same bytes do not matter.
      parameters:
        - name: Idempotency-Key
          in: header
          required: false
          schema: { type: string, minLength: 1, maxLength: 255 }
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema: { $ref: '#/components/schemas/JobSubmission' }
      responses:
        '202':
          description: Accepted (or, for a replayed idempotent request, the same job again).
          headers:
            Location: { $ref: '#/components/headers/Location' }
            Retry-After: { $ref: '#/components/headers/RetryAfter' }
            Idempotent-Replayed:
              description: '`true` when this answers an earlier request with the same key.'
              schema: { type: string, enum: ['true'] }
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Job' }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '413': { $ref: '#/components/responses/Problem' }
        '415': { $ref: '#/components/responses/Problem' }
        '422': { $ref: '#/components/responses/Problem' }
        '503': { $ref: '#/components/responses/Unavailable' }
        default: { $ref: '#/components/responses/Problem' }
    get:
      tags: [jobs]
      operationId: listJobs
      summary: The caller's jobs, newest first.
      parameters:
        - name: state
          in: query
          required: false
          schema: { $ref: '#/components/schemas/JobState' }
        - name: limit
          in: query
          required: false
          schema: { type: integer, minimum: 1, maximum: 100, default: 20 }
        - name: cursor
          in: query
          required: false
          description: The `next_cursor` of the previous page.
          schema: { type: string }
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/JobPage' }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/jobs/{id}:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [jobs]
      operationId: getJob
      summary: A job's state, progress, attempts, error and links.
      responses:
        '200':
          description: The job.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Job' }
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
    delete:
      tags: [jobs]
      operationId: deleteJob
      summary: Cancel a queued or running job, or delete a finished one and its outputs.
      description: |
        A queued job is canceled at once (200). A running job gets its cancellation flag
        set and stops at the engine's next stage (202, `cancel_requested: true`). A finished
        job (succeeded, failed or canceled) is deleted with its outputs, and its inputs
        unless another job or an asset uses them (204).
      responses:
        '200':
          description: The queued job, now canceled.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Job' }
        '202':
          description: The running job, asked to stop.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Job' }
        '204':
          description: Deleted.
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        '409': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/jobs/{id}/result:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [jobs]
      operationId: getJobResult
      summary: The rigged target (GLB; morph targets sparse where that is smaller).
      description: &download |
        Outputs are immutable once the job has succeeded: strong `ETag` (the quoted SHA-256
        of the bytes), `Cache-Control: private, max-age=31536000, immutable`,
        `Accept-Ranges: bytes`. `If-None-Match` answers 304, a failing `If-Match` 412. One
        `Range: bytes=` range answers 206 with `Content-Range` (416 outside the file);
        `If-Range` with a different ETag, or a multi-range request, gets the whole file.
      parameters: &downloadParams
        - { name: Range, in: header, required: false, schema: { type: string, examples: ['bytes=0-1048575'] } }
        - { name: If-Range, in: header, required: false, schema: { type: string } }
        - { name: If-None-Match, in: header, required: false, schema: { type: string } }
        - { name: If-Match, in: header, required: false, schema: { type: string } }
      responses:
        '200':
          description: The whole file.
          headers: &downloadHeaders
            ETag: { $ref: '#/components/headers/ETag' }
            Cache-Control: { $ref: '#/components/headers/CacheControl' }
            Content-Length: { $ref: '#/components/headers/ContentLength' }
            Accept-Ranges: { schema: { type: string, enum: [bytes] } }
          content:
            model/gltf-binary:
              schema: { type: string, contentMediaType: model/gltf-binary }
        '206':
          description: The requested range.
          headers:
            ETag: { $ref: '#/components/headers/ETag' }
            Cache-Control: { $ref: '#/components/headers/CacheControl' }
            Content-Length: { $ref: '#/components/headers/ContentLength' }
            Content-Range: { schema: { type: string, examples: ['bytes 0-1048575/6791272'] } }
          content:
            model/gltf-binary:
              schema: { type: string, contentMediaType: model/gltf-binary }
        '304':
          description: Not modified (If-None-Match matched).
          headers:
            ETag: { $ref: '#/components/headers/ETag' }
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        '409': { $ref: '#/components/responses/Problem' }
        '412': { $ref: '#/components/responses/Problem' }
        '416': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/jobs/{id}/report:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [jobs]
      operationId: getJobReport
      summary: The transfer report (JSON), with the same download semantics as the result.
      description: *download
      parameters: *downloadParams
      responses:
        '200':
          description: The whole report.
          headers: *downloadHeaders
          content:
            application/json:
              schema: { $ref: '#/components/schemas/Report' }
        '206':
          description: The requested range (a slice of the JSON text, not JSON itself).
          headers:
            ETag: { $ref: '#/components/headers/ETag' }
            Content-Range: { schema: { type: string } }
          content:
            application/json:
              schema: {}
        '304':
          description: Not modified.
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        '409': { $ref: '#/components/responses/Problem' }
        '412': { $ref: '#/components/responses/Problem' }
        '416': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /v1/jobs/{id}/events:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [jobs]
      operationId: getJobEvents
      summary: Server-sent events of the job's state and progress.
      description: |
        Each event is `event: job` with `data:` the job (as `GET /v1/jobs/{id}`). The first
        is sent at once, then one per change of state, stage, progress or attempt; the
        stream ends after the event with a final state (succeeded, failed, canceled).
      responses:
        '200':
          description: The event stream.
          content:
            text/event-stream:
              itemSchema:
                type: object
                required: [event, data]
                properties:
                  event: { type: string, const: job }
                  data:
                    type: string
                    contentMediaType: application/json
                    contentSchema: { $ref: '#/components/schemas/Job' }
        '401': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        default: { $ref: '#/components/responses/Problem' }
  /healthz:
    get:
      tags: [operations]
      operationId: healthz
      summary: The process answers.
      security: []
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema:
                type: object
                required: [status]
                properties:
                  status: { type: string, enum: [ok] }
  /readyz:
    get:
      tags: [operations]
      operationId: readyz
      summary: The database and the blob store are reachable.
      security: []
      responses:
        '200':
          description: Ready.
          content:
            application/json:
              schema:
                type: object
                required: [status, database]
                properties:
                  status: { type: string, enum: [ready] }
                  database: { type: string, enum: [sqlite, postgres] }
                  storage: { type: string }
        '503': { $ref: '#/components/responses/Unavailable' }
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics.
      description: |
        `rigtransfer_jobs{state}` and `rigtransfer_queue_depth` (from the database, the same
        on every node); this process's `rigtransfer_upload_bytes_total`,
        `rigtransfer_jobs_submitted_total`, `rigtransfer_job_attempts_total{outcome}`,
        `rigtransfer_job_duration_seconds` and `rigtransfer_stage_duration_seconds{stage}`
        histograms.
      security: []
      responses:
        '200':
          description: Prometheus text exposition format 0.0.4.
          content:
            text/plain:
              schema: { type: string }
        default: { $ref: '#/components/responses/Problem' }
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: A token from RIGTRANSFER_API_TOKENS (tenant:token,...), or the generated DATA_DIR/api-token.
  parameters:
    JobId:
      name: id
      in: path
      required: true
      schema: { type: string, pattern: '^job_[0-9a-f]{32}$' }
  headers:
    Location:
      description: The created or existing resource.
      schema: { type: string }
    RetryAfter:
      description: Seconds to wait before polling or retrying.
      schema: { type: integer, minimum: 0 }
    ETag:
      description: The quoted SHA-256 of the bytes.
      schema: { type: string }
    CacheControl:
      schema: { type: string, examples: ['private, max-age=31536000, immutable'] }
    ContentLength:
      schema: { type: integer, minimum: 0 }
  responses:
    Problem:
      description: An error (RFC 9457).
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
    Unavailable:
      description: The queue is full, or the service is not ready; retry after the given seconds.
      headers:
        Retry-After: { $ref: '#/components/headers/RetryAfter' }
      content:
        application/problem+json:
          schema: { $ref: '#/components/schemas/Problem' }
  schemas:
    Problem:
      type: object
      description: RFC 9457 problem details.
      required: [type, title, status, detail, code]
      properties:
        type: { type: string, format: uri, examples: ['urn:rigtransfer:problem:invalid_landmarks'] }
        title: { type: string }
        status: { type: integer, minimum: 100, maximum: 599 }
        detail:
          type: string
          description: Written for the client; names the part, field or header at fault.
        code:
          type: string
          enum:
            - unauthorized
            - not_found
            - method_not_allowed
            - invalid_request
            - invalid_multipart
            - unsupported_media_type
            - missing_part
            - unknown_part
            - duplicate_part
            - unknown_asset
            - invalid_source
            - invalid_target
            - invalid_landmarks
            - invalid_options
            - transfer_failed
            - io_error
            - worker_lost
            - idempotency_key_reused
            - payload_too_large
            - job_not_finished
            - job_busy
            - precondition_failed
            - range_not_satisfiable
            - queue_full
            - not_ready
            - internal
    JobSubmission:
      type: object
      description: |
        Each file part carries the file, or the whole content `asset:sha256:<hex>` naming an
        uploaded asset. Client file names are ignored.
      required: [source, source_landmarks, target, target_landmarks]
      properties:
        source:
          type: string
          contentMediaType: model/gltf-binary
          description: The rigged source, GLB or glTF with embedded data URIs (external URIs are refused).
        source_landmarks:
          type: string
          contentMediaType: application/json
          description: |
            Landmarks on the source skin: `{"units"?: "m"|"cm"|"mm"|"in"|"ft", "mesh"?: "<node or mesh name>", "landmarks": [{"name", "vertex" | "position" | "triangle"+"barycentric"}]}`.
            When both landmark files declare `units`, their ratio sizes the transferred shapes
            (option `shape_scale`); an unknown unit is refused as `invalid_landmarks`. Where the
            source has several skinned meshes and option `skin_mesh` names none, the one `mesh`
            names is the skin (a warning says so when it is not the largest, or when it names
            none of them and the largest is used).
        target:
          type: string
          contentMediaType: model/gltf-binary
          description: The face to rig, GLB, glTF or OBJ.
        target_landmarks:
          type: string
          contentMediaType: application/json
          description: |
            Landmarks on the target, in the same format as `source_landmarks`. Where the
            target file has several mesh nodes and option `target_mesh` names none, the
            landmarks' `mesh` chooses the target (with a warning in the report); with
            neither, the job fails as `invalid_target` listing the meshes.
        options:
          type: string
          contentMediaType: application/json
          description: Transfer options (JSON object; every field optional, unknown fields refused).
    JobState:
      type: string
      enum: [queued, running, succeeded, failed, canceled]
    Job:
      type: object
      required: [id, state, progress, attempts, max_attempts, cancel_requested, created_at, updated_at, started_at, finished_at, error, result, report, links]
      properties:
        id: { type: string, pattern: '^job_[0-9a-f]{32}$' }
        state: { $ref: '#/components/schemas/JobState' }
        progress:
          type: object
          required: [stage, fraction]
          properties:
            stage:
              type: [string, 'null']
              description: claimed, reading, landmarks, tps, refine, stk, relax, correspondence, layers, attributes, shapes, skeleton, animation, writing, storing, done.
            fraction: { type: number, minimum: 0, maximum: 1 }
        attempts: { type: integer, minimum: 0 }
        max_attempts: { type: integer, minimum: 1 }
        cancel_requested: { type: boolean }
        created_at: { type: string, format: date-time }
        updated_at: { type: string, format: date-time }
        started_at: { type: [string, 'null'], format: date-time }
        finished_at: { type: [string, 'null'], format: date-time }
        error:
          description: Why the job failed (while queued for a retry, why the last attempt did).
          oneOf:
            - { $ref: '#/components/schemas/Problem' }
            - { type: 'null' }
        result:
          oneOf:
            - { $ref: '#/components/schemas/Output' }
            - { type: 'null' }
        report:
          oneOf:
            - { $ref: '#/components/schemas/Output' }
            - { type: 'null' }
        links:
          type: object
          required: [self, events]
          properties:
            self: { type: string }
            events: { type: string }
            result: { type: string }
            report: { type: string }
    Output:
      type: object
      required: [href, size, sha256]
      properties:
        href: { type: string }
        size: { type: integer, minimum: 0 }
        sha256: { type: string, pattern: '^[0-9a-f]{64}$' }
    JobPage:
      type: object
      required: [jobs, next_cursor]
      properties:
        jobs:
          type: array
          items: { $ref: '#/components/schemas/Job' }
        next_cursor: { type: [string, 'null'] }
    Asset:
      type: object
      required: [id, sha256, size, created_at]
      properties:
        id: { type: string, pattern: '^sha256:[0-9a-f]{64}$' }
        sha256: { type: string, pattern: '^[0-9a-f]{64}$' }
        size: { type: integer, minimum: 1 }
        created_at: { type: string, format: date-time }
    Report:
      type: object
      description: The engine's transfer report (see transfer::report); key fields listed.
      required: [version, warnings, timings]
      properties:
        version: { type: integer }
        landmarks:
          type: object
          description: |
            The landmark pairs: names `used` (after the `landmark_outliers` stage), names on one
            side only (`ignored_source_only`, `ignored_target_only`), the landmark TPS's
            `tps_residual`, each used landmark's `leave_one_out` error (how far the interpolating
            TPS through all the others misses it; a summary in target units, all zeros below 8
            landmarks) and the `outliers` left out (option `drop_landmark_outliers`: `name`, the
            `reason` (`leave_one_out`, or `swapped` with `swapped_with`, found by the folds of
            the landmark warp), its leave-one-out `error` and the `median_error` of the rest when
            it was dropped, null when too few landmarks to screen), and
            `warp_folds`, the skin triangles the landmark warp alone turns inside out (0 for a
            consistent set; a warning names the landmarks nearest them above 0.1 % of the skin),
            and `off_target`, a summary of the used target landmarks' distances from the target
            surface in target units (about 0 for landmarks on the mesh; those beyond 2 % of its
            diagonal are named in a warning, and a median beyond 10 % fails the job with
            `transfer_failed`), and `off_source`, the same for the source landmarks against the
            source skin (count 0 unless some source landmark is given by position alone).
          properties:
            used: { type: array, items: { type: string } }
            ignored_source_only: { type: array, items: { type: string } }
            ignored_target_only: { type: array, items: { type: string } }
            tps_residual: { type: object, additionalProperties: true }
            leave_one_out: { type: object, additionalProperties: true }
            outliers:
              type: array
              items:
                type: object
                required: [name, reason, swapped_with, error, median_error]
                properties:
                  name: { type: string }
                  reason: { type: string, enum: [leave_one_out, swapped] }
                  swapped_with: { type: [string, 'null'] }
                  error: { type: [number, 'null'] }
                  median_error: { type: [number, 'null'] }
            warp_folds: { type: integer, minimum: 0 }
            off_target: { type: object, additionalProperties: true }
            off_source: { type: object, additionalProperties: true }
        orientation:
          type: object
          description: |
            The `orient_target` vote: sampled skin points whose normals agree with the target's
            (`facing`) and point the opposite way (`facing_away`), and whether the target was
            therefore matched with its winding reversed (`flipped`); before it, `rewound`
            triangles wound against their neighbours were turned over to agree with them.
          properties:
            facing: { type: integer }
            facing_away: { type: integer }
            flipped: { type: boolean }
            rewound: { type: integer, minimum: 0 }
        scale:
          type: object
          description: |
            `target_per_source` (the landmark TPS's cube root of det A), `declared_target_per_source`
            (the ratio of the landmark files' units, null unless both declare one),
            `inferred_target_per_source` (option `infer_units`: where a file declares no unit,
            the one ratio of units within 25 % of the landmarks' scale; null otherwise), `shapes`
            (the scale shape deltas were given) and `shapes_from` (`units`, `inferred_units`,
            `landmarks` or `linear`), `layer_depths`/`layer_depths_from` (the same for
            surface-layer depths, `units`, `inferred_units` or `landmarks`), `shapes_turn` (option `shape_turn`: the rotation shape deltas were
            turned by, `from` `rigid_skin` (fitted to the dense correspondence on the skin the
            rig's dominant joint carries alone, that joint's name in `joint`, over `pairs`
            target vertices) or `landmarks` (their rigid fit; also the fallback), and
            `degrees_from_landmarks`, the angle between the two).
          properties:
            target_per_source: { type: number }
            declared_target_per_source: { type: [number, 'null'] }
            inferred_target_per_source: { type: [number, 'null'] }
            shapes: { type: number }
            shapes_from: { type: string, enum: [units, inferred_units, landmarks, linear] }
            layer_depths: { type: number }
            layer_depths_from: { type: string, enum: [units, inferred_units, landmarks] }
            shapes_turn:
              type: object
              properties:
                from: { type: string, enum: [rigid_skin, landmarks] }
                joint: { type: [string, 'null'] }
                pairs: { type: integer }
                degrees_from_landmarks: { type: [number, 'null'] }
        refine:
          type: object
          description: |
            The `refine` stage: one entry per refit (`iterations`: stiffness, pairs, trusted and
            rejected samples, border pairs), the folds a single stick of the landmark warp would
            have made (`folds_straight`), what the target offered the border pairs
            (`target_border`: `open`, `rim` or `creases` for a closed target (option `match_rims`), or `none`), and the source
            border vertices of the mouth opening whose pairs option `mouth_border_looseness`
            loosens (`mouth_border_vertices`, 0 when no loop lies near the lip landmarks; each
            refit's `mouth_border_pairs` counts those paired), and whether stage
            `compatible_matches` ran (`compatible_matches`, option `compatible_matches`: by
            default on closed targets only; each refit's `compatible` counts the samples whose
            nearest point faced away and that were matched to the nearest point facing their
            way instead).
          properties:
            iterations: { type: array, items: { type: object, additionalProperties: true } }
            folds_straight: { type: integer }
            target_border: { type: string, enum: [none, open, rim, creases] }
            mouth_border_vertices: { type: integer }
            compatible_matches: { type: boolean }
        stick:
          type: object
          description: |
            STK (§5.3, Eq. 4): `n_source_vertices`, their `projection_distance` to the target
            (target units) and its `projection_histogram`, the `folds` and `collapsed`
            triangles, and the skin vertices left at their warped position because their
            match was not trusted (option `stick_trusted_only`), by reason: `kept_too_far`
            (no target surface within `match_max_distance`: the part a cropped scan, a face
            mask or a hole lacks, named in a warning when there are any), `kept_normal`,
            `kept_border`.
          properties:
            n_source_vertices: { type: integer, minimum: 0 }
            projection_distance: { type: object, additionalProperties: true }
            projection_histogram: { type: object, additionalProperties: true }
            folds: { type: integer, minimum: 0 }
            collapsed: { type: integer, minimum: 0 }
            kept_too_far: { type: integer, minimum: 0 }
            kept_normal: { type: integer, minimum: 0 }
            kept_border: { type: integer, minimum: 0 }
        relax:
          type: object
          description: |
            The `relax` stage: rounds run (`iterations`, 0 when off; with
            `relax_adaptive_rounds` up to 3 × `relax_iterations` by the landmarks'
            `landmark_spread`, their median leave-one-out error in source edges), umbrella steps per round,
            how far the stuck skin slid along the target (`shift`, target units), folds before
            and after, the flow's heavy-ball `momentum`, and the skin vertices held at their
            landmark's target point (`pinned`, option `relax_pin_landmarks`), and the skin
            border vertices held on the target's border in the last round (`border_held`,
            option `relax_hold_borders`), the rings around each pin over which each round
            smooths the correction less and the skin vertices within them (`pin_falloff`,
            0 without pins, and `near_pins`, option `relax_pin_falloff`), the weight of
            the source's own ring shape in the
            flow (`rest_shape`, option `relax_rest_shape`), the neighbour weights of the
            flow's smoothing and ring offsets (`laplacian`: `uniform`, `cotangent` or
            `mean_value`, option `skin_laplacian`; null when the stage was off), and the stuck skin's mean
            one-ring distortion against similar copies of the source's rings before and
            after the stage (`distortion_before`, `distortion_after`; 0 = every ring a
            turned and scaled copy).
          properties:
            iterations: { type: integer }
            smoothing_steps: { type: integer }
            shift: { type: object, additionalProperties: true }
            folds_before: { type: integer }
            folds_after: { type: integer }
            momentum: { type: number }
            pinned: { type: integer }
            border_held: { type: integer }
            rest_shape: { type: number }
            laplacian:
              type: [string, "null"]
              enum: [uniform, cotangent, mean_value, null]
            pin_falloff: { type: integer }
            near_pins: { type: integer }
            landmark_spread: { type: number }
            distortion_before: { type: number }
            distortion_after: { type: number }
        correspondence:
          type: object
          description: |
            Where each target vertex sits on the stuck source skin (§5.5): `n_target_vertices`,
            their `distance` from it (target units), how far the lookup surface lies from the
            stuck skin (`lookup_offset`, per skin vertex; option `correspondence_smoothing_steps`),
            the vertices moved to a triangle facing their way (`refaced`) or left facing away
            (`facing_kept`; option `facing_correspondence`), those facing away but farther than
            `facing_max_offset` from the stuck skin and so not tested (`facing_off_skin`: a
            closed shell's inner sheet), the `tears` stage's `candidates`,
            `torn` and `mended` (option `mend_tears`), and `beyond_source`: the target vertices
            whose match lies on the skin's border farther than its `threshold` (option
            `beyond_source_distance` × the stuck skin's diagonal, target units), where the
            target covers more than the source (a bust, a longer neck, eye sockets), their
            `count` and `distance` summary and how many had their shape deltas `faded` out
            (option `beyond_source_fade`); a warning names them when there are any.
          properties:
            n_target_vertices: { type: integer, minimum: 0 }
            distance: { type: object, additionalProperties: true }
            lookup_offset: { type: object, additionalProperties: true }
            refaced: { type: integer, minimum: 0 }
            facing_kept: { type: integer, minimum: 0 }
            facing_off_skin: { type: integer, minimum: 0 }
            tears: { type: object, additionalProperties: true }
            beyond_source:
              type: object
              properties:
                count: { type: integer, minimum: 0 }
                threshold: { type: number }
                distance: { type: object, additionalProperties: true }
                faded: { type: integer, minimum: 0 }
        layers:
          type: object
          description: |
            The dense warp that carries the inner structures and the skeleton (§5.4):
            its `n_centres`, `regularisation` and `residual` against the stuck skin (target
            units), and whether where the influence objects sit under the source skin came
            from an earlier transfer of the same rig (`placement_reused`: the worker kept the
            parsed rig with what transfers computed from it alone; always false from the CLI),
            and the joints that move with the one rigid layer they carry (`rigid_joints`, by
            name: the jaw hinge with the lower teeth, an eye joint with its eyeball; option
            `rigid_layer_joints`), and stage `mirror_pivots` (`mirror`: the `share`
            (`pivot_mirror_share`) by which each eye pivot moved towards its partner's
            reflection in the face's mirror plane, the `landmark_pairs` that defined that
            plane (0: the stage did not run), their `pair_residual` (RMS distance of a
            pair's left landmark from its right one's reflection, target units) and how far
            each influence object's pivot `moved`, target units, in their order).
          properties:
            n_centres: { type: integer }
            regularisation: { type: number }
            residual: { type: object, additionalProperties: true }
            placement_reused: { type: boolean }
            rigid_joints: { type: array, items: { type: string } }
            mirror:
              type: object
              properties:
                share: { type: number, minimum: 0, maximum: 1 }
                landmark_pairs: { type: integer, minimum: 0 }
                pair_residual: { type: number, minimum: 0 }
                moved: { type: array, items: { type: number, minimum: 0 } }
        influence_objects:
          type: array
          description: |
            Each influence object (inner structure, muscle sheet) as carried: its `mapping`
            (`surface`, `rigid` or `warp`), the Fig. 15 distances to the skin on both sides
            (`source_summary`, `target_summary` and per vertex), `depth_change_mean`, the share
            of its vertices within `surface_layer_depth` of the source skin (`skin_contact`),
            and for a rigid layer its `rigid_scale`: the `scale` (target units per source unit)
            and where it came `from` (`warp`: the dense warp's fit over the object; `skin`: the
            skin correspondence around it, option `rigid_layer_scale`) and its `rigid_turn`:
            where its rotation came `from` (`turn`: the head's, for a layer not pinned at its
            joint, option `rigid_layer_turn`; `warp`: the dense warp's fit) and that rotation's
            `angle_from_warp` in degrees; null otherwise; for a
            surface layer its `anchors` on the source skin (option `surface_layer_anchor`):
            vertices turned from a nearest point facing away to the nearest facing one
            (`facing_turned`) and vertices at their foot along the skin's normals (`feet`);
            null otherwise.
          items:
            type: object
            properties:
              name: { type: string }
              mapping: { type: string, enum: [warp, surface, rigid] }
              n_vertices: { type: integer }
              depth_change_mean: { type: number }
              skin_contact: { type: number, minimum: 0, maximum: 1 }
              rigid_scale:
                type: [object, 'null']
                properties:
                  scale: { type: number }
                  from: { type: string, enum: [warp, skin] }
              rigid_turn:
                type: [object, 'null']
                properties:
                  from: { type: string, enum: [warp, turn] }
                  angle_from_warp: { type: number, minimum: 0 }
              anchors:
                type: [object, 'null']
                properties:
                  facing_turned: { type: integer, minimum: 0 }
                  feet: { type: integer, minimum: 0 }
        open_mouth:
          type: object
          description: |
            Stage `open_mouth` (option `match_open_mouth`): whether it ran (the source has
            `open_mouth_shape`, or one shape named like it but for case and separators:
            `shape` is its name), the opening of that shape read off the `pairs` of landmarks
            close together on the source (`opening`), and whether the source was posed to
            it (`posed`, from 0.1): the `joint` turned with it by `degrees`, the share of the
            shape's squared motion that turn reproduces through the skin weights
            (`explained`; a joint is turned from 0.5, never the skin's dominant one), and the
            influence objects moved with the pose (`moved_objects`).
          properties:
            ran: { type: boolean }
            shape: { type: [string, 'null'] }
            pairs: { type: integer, minimum: 0 }
            opening: { type: number }
            posed: { type: boolean }
            joint: { type: [string, 'null'] }
            degrees: { type: number, minimum: 0 }
            explained: { type: number, maximum: 1 }
            moved_objects: { type: array, items: { type: string } }
        open_mouth:
          type: object
          description: |
            Stage `open_mouth` (option `match_open_mouth`): whether it ran (the source has
            `open_mouth_shape`), the opening of that shape read off the `pairs` of landmarks
            close together on the source (`opening`), and whether the source was posed to
            it (`posed`, from 0.1): the `joint` turned with it by `degrees` and the influence
            objects moved with the pose (`moved_objects`).
          properties:
            ran: { type: boolean }
            shape: { type: [string, 'null'] }
            pairs: { type: integer, minimum: 0 }
            opening: { type: number }
            posed: { type: boolean }
            joint: { type: [string, 'null'] }
            degrees: { type: number, minimum: 0 }
            moved_objects: { type: array, items: { type: string } }
        target_parts:
          type: object
          description: |
            Stage `target_parts` (option `bind_target_parts`): connected pieces of the target
            that hold no landmark and are not the largest (`loose_parts`, their
            `loose_vertices`), and per influence object those bound to it (`bound`): a part
            whose vertices lie at a median `median_offset` (target units) of at most
            `target_part_max_offset` × the object's RMS radius (`object_radius`) from its
            surface, and nearer it than the skin, follows the `joint` carrying the object with
            weight 1 and takes no shape deltas (eyes, teeth or tongue modelled in the head
            mesh). `fit` (option `fit_target_parts`): how a rigid object was fitted onto its
            parts (`iterations`, the parts' RMS distance to it `rms_before` and `rms_after`,
            how far its centroid `moved`, its `scale` factor); null when it was not.
          properties:
            ran: { type: boolean }
            loose_parts: { type: integer, minimum: 0 }
            loose_vertices: { type: integer, minimum: 0 }
            bound:
              type: array
              items:
                type: object
                properties:
                  object: { type: string }
                  joint: { type: string }
                  parts: { type: integer, minimum: 1 }
                  vertices: { type: integer, minimum: 1 }
                  median_offset: { type: number, minimum: 0 }
                  object_radius: { type: number, minimum: 0 }
                  fit:
                    type: [object, 'null']
                    properties:
                      iterations: { type: integer, minimum: 1 }
                      rms_before: { type: number, minimum: 0 }
                      rms_after: { type: number, minimum: 0 }
                      moved: { type: number, minimum: 0 }
                      scale: { type: number, exclusiveMinimum: 0 }
        denoise:
          type: object
          description: |
            The `target_denoise` stage (option `denoise_target`): the target's measured `noise`
            (as `shape_smoothing.target_noise`, of the target as given; 0 when off), the Taubin
            λ|μ `iterations` applied to the surface the transfer matches against (0: none, the
            target measured clean), the border vertices smoothed `along_border` (by their
            neighbours on it, so the rim is not pulled inwards) and how far the filter `moved`
            the vertices (target units). The output keeps the target's own vertices.
          properties:
            noise: { type: number, minimum: 0 }
            iterations: { type: integer, minimum: 0 }
            along_border: { type: integer, minimum: 0 }
            moved: { type: object, additionalProperties: true }
        shapes:
          type: array
          description: |
            One entry per transferred shape: its `name`, its largest vertex displacement on
            the source (`source_max_displacement`, source units) and on the target
            (`target_max_displacement`, target units), the target vertices it moves
            (`moved_vertices`) and its position and normal deltas stage `shape_floor` set to
            zero (`floored_deltas`).
          items:
            type: object
            properties:
              name: { type: string }
              source_max_displacement: { type: number, minimum: 0 }
              target_max_displacement: { type: number, minimum: 0 }
              moved_vertices: { type: integer, minimum: 0 }
              floored_deltas: { type: integer, minimum: 0 }
        shape_floor:
          type: object
          description: |
            The `shape_floor` stage (option `shape_delta_floor`, the `floor`: the fraction of a
            shape's largest delta below which a delta becomes exactly zero): the position and
            normal deltas it set to zero (`floored_deltas`), all deltas written (`deltas`,
            vertices × arrays) and how many of them are zero (`zero_deltas`), which the GLB's
            sparse morph targets leave out.
          properties:
            floor: { type: number, minimum: 0, maximum: 1 }
            floored_deltas: { type: integer, minimum: 0 }
            deltas: { type: integer, minimum: 0 }
            zero_deltas: { type: integer, minimum: 0 }
        shape_smoothing:
          type: object
          description: |
            The `shape_smoothing` stage: whether the amount followed the input (`adaptive`, option
            `shape_smoothing_adaptive`), the target's measured `target_noise` (the median normal
            roughness its curvature does not explain, over the median edge length) and the
            landmarks' `landmark_spread` (their median leave-one-out error in source edge lengths),
            the total `amount` (steps × λ at the source's resolution), the umbrella `steps` applied
            and each step's `lambda` on the target. Both measures are 0 when not measured.
          properties:
            adaptive: { type: boolean }
            target_noise: { type: number, minimum: 0 }
            landmark_spread: { type: number, minimum: 0 }
            amount: { type: number, minimum: 0 }
            steps: { type: integer, minimum: 0 }
            lambda: { type: number, minimum: 0 }
        warnings: { type: array, items: { type: string } }
        source_from_cache:
          type: boolean
          description: The worker reused the source rig a previous job read from the same bytes with the same skin_mesh and limits options and, without skin_mesh, a source landmark file naming the same mesh.
        timings:
          type: array
          description: Wall time per stage in order. `read` (first) parses the inputs; `write` (last) encodes the GLB and streams it to blob storage as it goes, so it includes the upload of the result.
          items:
            type: object
            properties:
              stage: { type: string }
              ms: { type: number }
      additionalProperties: true
