asyncapi: 3.0.0
info:
  title: roompose asynchronous API
  version: 0.1.0
  description: |
    Everything roompose sends and receives asynchronously: MQTT (VDA 5050 2.1 or 3.0, chosen
    per sensor with `sensors[].vda5050.version`: visualization, instantActions with
    initPosition / initializePosition and the map actions downloadMap / enableMap /
    deleteMap, an optional minimal state with maps[] and errors, an optional connection topic
    with a last will, roompose's own pose and status topics, and the odometry input topic)
    and the WebSocket pose stream of the HTTP service. The 2.1 ↔ 3.0 table is in docs/mqtt.md.

    Topic levels in braces are settings: `interface` (`mqtt.vda5050_interface`, default
    `uagv`), `major` (2.1 sensors: `mqtt.vda5050_major_version`, default `v2`; 3.0 sensors:
    `v3`; `sensors[].vda5050.major_version` overrides), `manufacturer` and
    `serial` (per sensor, `sensors[].vda5050`), `prefix` (`mqtt.roompose_prefix`, default
    `roompose`), `sensor` (the sensor id). Units are SI (metres, radians); angles wrap to
    [-pi, pi]. No message ever carries NaN or infinity.
  license:
    name: Apache-2.0
defaultContentType: application/json

servers:
  broker:
    host: 127.0.0.1:1883
    protocol: mqtt
    description: The broker named by `mqtt.url` (`mqtt://` or `mqtts://`, optional credentials).
  broker-tls:
    host: 127.0.0.1:8883
    protocol: secure-mqtt
    description: The same with TLS (`mqtts://`, `mqtt.ca_file`, optional client certificate).
  http:
    host: 127.0.0.1:8350
    protocol: ws
    description: The roompose HTTP service (`http.host`, `http.port`).

channels:
  visualization:
    address: "{interface}/{major}/{manufacturer}/{serial}/visualization"
    title: VDA 5050 visualization
    description: |
      One message per pose (the sensor rate, 8 Hz) or at most `mqtt.visualization_max_hz`.
      QoS 0, not retained. Off with `mqtt.publish.visualization: false`. 2.1 sensors send
      `visualization` (agvPosition), 3.0 sensors `visualizationV3` (mobileRobotPosition).
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: &vdaParams
      interface: {$ref: "#/components/parameters/interface"}
      major: {$ref: "#/components/parameters/major"}
      manufacturer: {$ref: "#/components/parameters/manufacturer"}
      serial: {$ref: "#/components/parameters/serial"}
    messages:
      visualization: {$ref: "#/components/messages/visualization"}
      visualizationV3: {$ref: "#/components/messages/visualizationV3"}
    bindings:
      mqtt: {bindingVersion: 0.2.0}
  instantActions:
    address: "{interface}/{major}/{manufacturer}/{serial}/instantActions"
    title: VDA 5050 instantActions
    description: |
      Subscribed with QoS 1, same shape in 2.1 and 3.0. `initPosition` / `initializePosition`
      (both names in both versions) sets the sensor's initial pose (and activates the stored
      room `mapId` names when it is not the active one). `downloadMap` fetches a room document
      from `mapDownloadLink` (http/https, bounded in size and time, `mapHash` checked) and
      stores it as `mapId@mapVersion`; `enableMap` activates it; `deleteMap` removes a stored
      version that no sensor has active. With `mqtt.publish.state`, `stateRequest` and
      `clearInstantActions` are answered too. Other actions are ignored; malformed messages
      are counted and skipped. Off with `mqtt.publish.instant_actions: false`.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *vdaParams
    messages:
      instantActions: {$ref: "#/components/messages/instantActions"}
  state:
    address: "{interface}/{major}/{manufacturer}/{serial}/state"
    title: VDA 5050 state (minimal, optional)
    description: |
      Off by default (the vehicle's own VDA 5050 adapter owns `state`). With
      `mqtt.publish.state: true`: at most `mqtt.state_max_hz` per sensor, after each step of
      an instant action (never superseded), and at once when the localization error comes or
      goes. Carries the position, the instant action states (2.1 `actionStates`, 3.0
      `instantActionStates`), `maps` (every stored room version, the active one ENABLED) and
      `errors` (`LOCALIZATION_ERROR` FATAL while lost; map errors); the other required fields
      are neutral placeholders. QoS 0, not retained.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *vdaParams
    messages:
      state: {$ref: "#/components/messages/state"}
      stateV3: {$ref: "#/components/messages/stateV3"}
  connection:
    address: "{interface}/{major}/{manufacturer}/{serial}/connection"
    title: VDA 5050 connection (optional)
    description: |
      Off by default (`mqtt.publish.connection: true` when roompose is the vehicle's
      adapter). Retained, QoS 1: `ONLINE` on every (re)connect, `OFFLINE` on clean shutdown,
      and the MQTT last will `CONNECTIONBROKEN` (2.1) / `CONNECTION_BROKEN` (3.0) when the
      process dies or loses the broker. The will's headerId and timestamp are those of the
      moment it was armed (as the spec says, outdated when delivered).
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *vdaParams
    messages:
      connection: {$ref: "#/components/messages/connection"}
  pose:
    address: "{prefix}/{sensor}/pose"
    title: roompose pose
    description: The full pose message (design.md), as produced. QoS 0, not retained.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: &ownParams
      prefix: {$ref: "#/components/parameters/prefix"}
      sensor: {$ref: "#/components/parameters/sensor"}
    messages:
      pose: {$ref: "#/components/messages/pose"}
  status:
    address: "{prefix}/{sensor}/status"
    title: roompose status
    description: |
      Retained, QoS 1. `online` while the sensor delivers poses (and on every (re)connect
      before its first); `stale` when its session is up but no pose came for
      `pipeline.stale_after_s`; `offline` when its device session is down (unplugged), on
      clean shutdown, and as the MQTT last will when the process dies or loses the broker.
      With `stale` / `offline` the last pose is sent once more with status `stale`
      (visualization `positionInitialized: false`).
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *ownParams
    messages:
      status: {$ref: "#/components/messages/status"}
  actions:
    address: "{prefix}/{sensor}/actions"
    title: roompose initPosition outcomes
    description: |
      QoS 1, not retained. One message per outcome of each `initPosition` /
      `initializePosition`: `accepted` (seeded), `rejected` (malformed), `failed` (e.g. an
      unknown `mapId`), then for an accepted one `confirmed` (the first tracking pose is within
      2 m / 0.5 rad of it), `overridden` (relocalization tracks elsewhere) or `unconfirmed`
      (no tracking pose within 10 s). Needs no VDA 5050 `state`.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *ownParams
    messages:
      initResult: {$ref: "#/components/messages/initResult"}
  odometry:
    address: "{prefix}/{sensor}/odometry"
    title: roompose odometry (input)
    description: |
      The vehicle's wheel odometry for one sensor (docs/odometry.md), the same JSON as REST
      `POST /api/v1/sensors/{id}/odometry`: one sample or `{"samples": [...]}`. Subscribed
      with QoS 0 for every configured sensor. Malformed payloads are counted
      (`odometry_malformed` in the MQTT status) and logged, never acted on; well-formed but
      bad samples are counted by reason in the sensor's status (`odometry.rejected`).
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *ownParams
    messages:
      odometry: {$ref: "#/components/messages/odometry"}
  wsPoses:
    address: /api/v1/ws/poses
    title: WebSocket pose stream
    description: |
      Pose messages as they are produced, latest value per client (a slow client skips
      poses, it never delays others). Query `sensor=` limits the stream to one sensor.
      A bearer token is needed once tokens are configured.
    servers: [{$ref: "#/servers/http"}]
    messages:
      pose: {$ref: "#/components/messages/pose"}
    bindings:
      ws:
        bindingVersion: 0.1.0
        method: GET
        query:
          type: object
          properties:
            sensor:
              type: string
              description: Only this sensor's poses (default all sensors).

operations:
  sendVisualization:
    action: send
    channel: {$ref: "#/channels/visualization"}
    messages:
      - {$ref: "#/channels/visualization/messages/visualization"}
      - {$ref: "#/channels/visualization/messages/visualizationV3"}
    bindings: {mqtt: {qos: 0, retain: false, bindingVersion: 0.2.0}}
  receiveInstantActions:
    action: receive
    channel: {$ref: "#/channels/instantActions"}
    messages: [{$ref: "#/channels/instantActions/messages/instantActions"}]
    bindings: {mqtt: {qos: 1, bindingVersion: 0.2.0}}
  sendState:
    action: send
    channel: {$ref: "#/channels/state"}
    messages:
      - {$ref: "#/channels/state/messages/state"}
      - {$ref: "#/channels/state/messages/stateV3"}
    bindings: {mqtt: {qos: 0, retain: false, bindingVersion: 0.2.0}}
  sendConnection:
    action: send
    channel: {$ref: "#/channels/connection"}
    messages: [{$ref: "#/channels/connection/messages/connection"}]
    bindings: {mqtt: {qos: 1, retain: true, bindingVersion: 0.2.0}}
  sendPose:
    action: send
    channel: {$ref: "#/channels/pose"}
    messages: [{$ref: "#/channels/pose/messages/pose"}]
    bindings: {mqtt: {qos: 0, retain: false, bindingVersion: 0.2.0}}
  sendStatus:
    action: send
    channel: {$ref: "#/channels/status"}
    messages: [{$ref: "#/channels/status/messages/status"}]
    bindings: {mqtt: {qos: 1, retain: true, bindingVersion: 0.2.0}}
  sendInitResult:
    action: send
    channel: {$ref: "#/channels/actions"}
    messages: [{$ref: "#/channels/actions/messages/initResult"}]
    bindings: {mqtt: {qos: 1, retain: false, bindingVersion: 0.2.0}}
  receiveOdometry:
    action: receive
    channel: {$ref: "#/channels/odometry"}
    messages: [{$ref: "#/channels/odometry/messages/odometry"}]
    bindings: {mqtt: {qos: 0, bindingVersion: 0.2.0}}
  streamPoses:
    action: send
    channel: {$ref: "#/channels/wsPoses"}
    messages: [{$ref: "#/channels/wsPoses/messages/pose"}]

components:
  parameters:
    interface: {description: "VDA 5050 interfaceName (`mqtt.vda5050_interface`).", default: uagv}
    major:
      description: "VDA 5050 major version: `mqtt.vda5050_major_version` (2.1 sensors) or `v3` (3.0 sensors)."
      enum: [v2, v3]
      default: v2
    manufacturer: {description: "`sensors[].vda5050.manufacturer`.", default: roompose}
    serial: {description: "`sensors[].vda5050.serial_number` (default: the sensor id)."}
    prefix: {description: "`mqtt.roompose_prefix`.", default: roompose}
    sensor: {description: The sensor id.}

  messages:
    visualization:
      name: visualization
      title: visualization (2.1)
      contentType: application/json
      payload: {$ref: "#/components/schemas/visualization"}
    visualizationV3:
      name: visualizationV3
      title: visualization (3.0)
      contentType: application/json
      payload: {$ref: "#/components/schemas/visualizationV3"}
    instantActions:
      name: instantActions
      contentType: application/json
      payload: {$ref: "#/components/schemas/instantActions"}
      examples:
        - name: initPosition
          payload:
            headerId: 17
            timestamp: "2026-12-13T08:00:00.00Z"
            version: 2.1.0
            manufacturer: Acme
            serialNumber: FL-07
            actions:
              - actionType: initPosition
                actionId: init-1
                blockingType: HARD
                actionParameters:
                  - {key: x, value: 1.5}
                  - {key: y, value: "-2.0"}
                  - {key: theta, value: 0.5}
                  - {key: mapId, value: hall-a}
                  - {key: lastNodeId, value: n3}
        - name: mapLifecycle
          summary: |
            3.0 download, enable and initialize in one message: map actions run in order, and
            an initialization naming a mapId waits for them.
          payload:
            headerId: 18
            timestamp: "2026-12-13T08:00:01.000Z"
            version: 3.0.0
            manufacturer: Acme
            serialNumber: FL-07
            actions:
              - actionType: downloadMap
                actionId: dl-1
                blockingType: NONE
                actionParameters:
                  - {key: mapId, value: hall-a}
                  - {key: mapVersion, value: "4"}
                  - {key: mapDownloadLink, value: "https://maps.example/hall-a/4.json"}
                  - {key: mapHash, value: "sha256:9f2c5d0b6f0e1c7a4b3d2e1f0a9b8c7d6e5f4a3b2c1d0e9f8a7b6c5d4e3f2a1b"}
              - actionType: enableMap
                actionId: en-1
                blockingType: NONE
                actionParameters:
                  - {key: mapId, value: hall-a}
                  - {key: mapVersion, value: "4"}
              - actionType: initializePosition
                actionId: init-2
                blockingType: NONE  # 3.0: instant actions are always NONE
                actionParameters:
                  - {key: x, value: 1.5}
                  - {key: y, value: -2.0}
                  - {key: theta, value: 0.5}
                  - {key: mapId, value: hall-a}
                  - {key: lastNodeId, value: n3}
    state:
      name: state
      title: state (2.1)
      contentType: application/json
      payload: {$ref: "#/components/schemas/state"}
    stateV3:
      name: stateV3
      title: state (3.0)
      contentType: application/json
      payload: {$ref: "#/components/schemas/stateV3"}
    connection:
      name: connection
      contentType: application/json
      payload: {$ref: "#/components/schemas/connection"}
    pose:
      name: pose
      contentType: application/json
      payload: {$ref: "#/components/schemas/poseMessage"}
      examples:
        - name: tracking
          payload:
            sensor: fl-07
            seq: 1234
            stamp: "2026-12-13T08:00:00.125Z"
            sensor_ts_ms: 1234567
            x: 1.2345
            y: -0.5
            theta: 0.1234
            covariance: [[1.0e-6, 0, 0], [0, 1.0e-6, 0], [0, 0, 1.0e-7]]
            quality: 0.97
            status: tracking
            room_id: hall-a@3
            matched_ratio: 0.93
            latency_ms: 1.8
            device: {x: 1.236, y: -0.498, theta: 0.1231, reflectors_used: 4}
    odometry:
      name: odometry
      contentType: application/json
      payload: {$ref: "#/components/schemas/odometry"}
      examples:
        - name: velocity
          payload: {stamp: 1234567, vx: 0.8, vy: 0.0, omega: 0.05}
        - name: batch
          payload:
            samples:
              - {stamp: 1234567, x: 12.31, y: -0.42, theta: 0.61}
              - {stamp: "2026-01-05T10:00:00.125Z", x: 12.35, y: -0.42, theta: 0.612}
    status:
      name: status
      contentType: text/plain
      payload:
        type: string
        enum: [online, stale, offline]
    initResult:
      name: initResult
      contentType: application/json
      payload: {$ref: "#/components/schemas/initResult"}

  schemas:
    initResult:
      type: object
      required: [sensor, action_id, action_type, result, reason, stamp]
      additionalProperties: false
      properties:
        sensor: {type: string}
        action_id: {type: string}
        action_type: {type: string, enum: [initPosition, initializePosition]}
        result: {type: string, enum: [accepted, rejected, failed, confirmed, overridden, unconfirmed]}
        reason: {type: string}
        stamp: {type: string, description: UTC ISO 8601 with milliseconds and `Z`.}
        pose:
          type: object
          description: The given pose (accepted) or the tracked one (confirmed / overridden).
          required: [x, y, theta]
          properties: {x: {type: number}, y: {type: number}, theta: {type: number}}
    odometrySample:
      type: object
      additionalProperties: false
      required: [stamp]
      description: |
        A stamp and either a velocity `vx, vy, omega` (vehicle frame; `vy` defaults to 0) or a
        cumulative odometry pose `x, y, theta` (the odometry's own frame), not both.
      properties:
        stamp:
          oneOf:
            - {type: integer, minimum: 0, maximum: 4294967295, description: ms of the sensor clock.}
            - {type: string, format: date-time, description: "ISO 8601 (UTC when no offset)."}
        vx: {type: number, description: Forward speed (m/s).}
        vy: {type: number, description: Leftward speed (m/s).}
        omega: {type: number, description: Yaw rate, counter-clockwise (rad/s).}
        x: {type: number, description: Odometry x (m).}
        y: {type: number, description: Odometry y (m).}
        theta: {type: number, description: Odometry heading (rad).}
      oneOf:
        - {required: [vx, omega], not: {anyOf: [{required: [x]}, {required: [y]}, {required: [theta]}]}}
        - {required: [x, y, theta], not: {anyOf: [{required: [vx]}, {required: [vy]}, {required: [omega]}]}}
    odometry:
      oneOf:
        - {$ref: "#/components/schemas/odometrySample"}
        - type: object
          additionalProperties: false
          required: [samples]
          properties:
            samples:
              type: array
              minItems: 1
              maxItems: 1000
              items: {$ref: "#/components/schemas/odometrySample"}
    header:
      type: object
      required: [headerId, timestamp, version, manufacturer, serialNumber]
      properties:
        headerId: {type: integer, description: "Per topic, +1 with each message sent."}
        timestamp:
          type: string
          format: date-time
          description: UTC ISO 8601 with milliseconds and `Z`.
          pattern: "^\\d{4}-\\d{2}-\\d{2}T\\d{2}:\\d{2}:\\d{2}\\.\\d{3}Z$"
        version:
          type: string
          description: "`mqtt.vda5050_version` (2.1, default 2.1.0) or `mqtt.vda5050_v3_version` (3.0, default 3.0.0)."
        manufacturer: {type: string}
        serialNumber: {type: string}
    agvPosition:
      type: object
      required: [x, y, theta, mapId, positionInitialized]
      properties:
        x: {type: number, description: Room frame, metres.}
        y: {type: number, description: Room frame, metres.}
        theta: {type: number, minimum: -3.141592653589793, maximum: 3.141592653589793}
        mapId: {type: string, description: "The pose's room as `ID@VERSION` (empty when none)."}
        positionInitialized:
          type: boolean
          description: |
            The integrity rule (docs/mqtt.md): true for `tracking` (this scan confirmed the
            pose); for `coasting` only when `mqtt.localized_max_std_m` > 0 (default 0) and the
            position standard deviation stays below it.
        localizationScore: {type: number, minimum: 0, maximum: 1, description: The pose quality.}
        deviationRange:
          type: number
          minimum: 0
          description: 2 x the standard deviation along the major axis of the x/y covariance (m).
    mobileRobotPosition:
      type: object
      required: [x, y, theta, mapId, localized]
      properties:
        x: {type: number, description: Room frame, metres.}
        y: {type: number, description: Room frame, metres.}
        theta: {type: number, minimum: -3.141592653589793, maximum: 3.141592653589793}
        mapId: {type: string, description: "The pose's room id, without the version (that is `maps[].mapVersion`)."}
        localized:
          type: boolean
          description: The same integrity rule as 2.1 `positionInitialized`.
        localizationScore: {type: number, minimum: 0, maximum: 1, description: The pose quality.}
        deviationRange:
          type: number
          minimum: 0
          description: 2 x the standard deviation along the major axis of the x/y covariance (m).
    visualizationV3:
      description: VDA 5050 3.0.0 visualization; header only without a finite pose.
      allOf:
        - {$ref: "#/components/schemas/header"}
        - type: object
          required: [referenceStateHeaderId]
          properties:
            referenceStateHeaderId: {type: integer, description: "headerId of the last state sent (0 before any)."}
            mobileRobotPosition: {$ref: "#/components/schemas/mobileRobotPosition"}
    actionState:
      type: object
      required: [actionId, actionStatus]
      properties:
        actionId: {type: string}
        actionType:
          type: string
          enum: [initPosition, initializePosition, downloadMap, enableMap, deleteMap,
                 stateRequest, clearInstantActions]
        actionStatus:
          type: string
          enum: [INITIALIZING, RUNNING, FINISHED, FAILED]
          description: downloadMap goes INITIALIZING → RUNNING → FINISHED | FAILED; the others FINISHED | FAILED.
        resultDescription: {type: string, description: "2.1: why it FAILED."}
        actionResult: {type: string, description: "3.0: why it FAILED."}
    maps:
      type: array
      description: Every stored room version (mapId = room id, mapVersion = version); the sensor's active one ENABLED.
      items:
        type: object
        required: [mapId, mapVersion, mapStatus]
        properties:
          mapId: {type: string}
          mapVersion: {type: string, pattern: "^[1-9][0-9]*$"}
          mapStatus: {type: string, enum: [ENABLED, DISABLED]}
    errors:
      type: array
      items:
        type: object
        required: [errorType, errorLevel]
        properties:
          errorType:
            type: string
            description: |
              `LOCALIZATION_ERROR` (FATAL; from `lost` until the pose is vouched for again),
              `DUPLICATE_MAP`, `UNKNOWN_MAP_ID`, `MAP_DOWNLOAD_FAILED`, `MAP_HASH_MISMATCH`,
              `INVALID_MAP`, `MAP_IN_USE`, `MAP_ACTION_FAILED` (WARNING; until the next map
              action is accepted).
          errorLevel: {type: string, enum: [WARNING, FATAL]}
          errorDescription: {type: string}
          errorReferences:
            type: array
            items:
              type: object
              required: [referenceKey, referenceValue]
              properties:
                referenceKey: {type: string, enum: [actionId, mapId, mapVersion]}
                referenceValue: {type: string}
    connection:
      allOf:
        - {$ref: "#/components/schemas/header"}
        - type: object
          required: [connectionState]
          properties:
            connectionState:
              type: string
              enum: [ONLINE, OFFLINE, CONNECTIONBROKEN, CONNECTION_BROKEN]
              description: "The will is CONNECTIONBROKEN in 2.1, CONNECTION_BROKEN in 3.0."
    visualization:
      description: |
        VDA 5050 2.1.0 visualization (the official schema's fields). Without a finite pose
        the message has the header only.
      allOf:
        - {$ref: "#/components/schemas/header"}
        - type: object
          properties:
            agvPosition: {$ref: "#/components/schemas/agvPosition"}
    instantActions:
      description: |
        VDA 5050 2.1.0 / 3.0.0 instantActions (`initPosition`, `initializePosition`,
        `downloadMap`, `enableMap`, `deleteMap` are acted upon).
      type: object
      required: [actions]
      properties:
        headerId: {type: integer}
        timestamp: {type: string}
        version: {type: string}
        manufacturer: {type: string}
        serialNumber: {type: string}
        actions:
          type: array
          items:
            type: object
            required: [actionId, actionType, blockingType]
            properties:
              actionType:
                type: string
                description: |
                  `initPosition`, `initializePosition`, `downloadMap`, `enableMap`, `deleteMap`;
                  with `mqtt.publish.state` also `stateRequest` (a state now) and
                  `clearInstantActions` (drops FINISHED / FAILED states); others are ignored.
              actionId: {type: string}
              blockingType: {type: string, enum: [NONE, SOFT, HARD]}
              actionParameters:
                type: array
                description: |
                  initPosition / initializePosition: `x`, `y`, `theta` (numbers or numeric
                  strings, metres / radians), optional `mapId` (stored room id, optionally
                  `@VERSION`) and `lastNodeId`. downloadMap: `mapId` (1-128 of letters,
                  digits, `_.-`), `mapVersion` (a positive integer as a string),
                  `mapDownloadLink` (http/https), optional `mapHash` (`sha256:HEX`, any
                  `ALGO:HEX`, or bare hex = SHA-256). enableMap / deleteMap: `mapId`,
                  `mapVersion`.
                items:
                  type: object
                  required: [key, value]
                  properties:
                    key: {type: string}
                    value: {type: [array, boolean, number, string, object]}
    state:
      description: Minimal VDA 5050 2.1.0 state (valid against the official schema).
      allOf:
        - {$ref: "#/components/schemas/header"}
        - type: object
          required: [orderId, orderUpdateId, lastNodeId, lastNodeSequenceId, nodeStates,
                     edgeStates, driving, actionStates, batteryState, operatingMode, errors,
                     safetyState]
          properties:
            orderId: {type: string, const: ""}
            orderUpdateId: {type: integer, const: 0}
            lastNodeId: {type: string, description: "From the last initPosition."}
            maps: {$ref: "#/components/schemas/maps"}
            lastNodeSequenceId: {type: integer}
            nodeStates: {type: array, maxItems: 0}
            edgeStates: {type: array, maxItems: 0}
            driving: {type: boolean}
            agvPosition: {$ref: "#/components/schemas/agvPosition"}
            actionStates:
              type: array
              description: The instant actions (2.1 has no separate list).
              items: {$ref: "#/components/schemas/actionState"}
            batteryState:
              type: object
              required: [batteryCharge, charging]
              properties:
                batteryCharge: {type: number}
                charging: {type: boolean}
            operatingMode: {type: string}
            errors: {$ref: "#/components/schemas/errors"}
            safetyState:
              type: object
              required: [eStop, fieldViolation]
              properties:
                eStop: {type: string}
                fieldViolation: {type: boolean}
    stateV3:
      description: Minimal VDA 5050 3.0.0 state (valid against the official schema).
      allOf:
        - {$ref: "#/components/schemas/header"}
        - type: object
          required: [orderId, orderUpdateId, lastNodeId, lastNodeSequenceId, nodeStates,
                     edgeStates, driving, actionStates, instantActionStates, powerSupply,
                     operatingMode, errors, safetyState]
          properties:
            maps: {$ref: "#/components/schemas/maps"}
            orderId: {type: string, const: ""}
            orderUpdateId: {type: integer, const: 0}
            lastNodeId: {type: string, description: "From the last initializePosition."}
            lastNodeSequenceId: {type: integer}
            nodeStates: {type: array, maxItems: 0}
            edgeStates: {type: array, maxItems: 0}
            driving: {type: boolean}
            mobileRobotPosition: {$ref: "#/components/schemas/mobileRobotPosition"}
            actionStates: {type: array, maxItems: 0, description: "Order actions: roompose has none."}
            instantActionStates:
              type: array
              items: {$ref: "#/components/schemas/actionState"}
            powerSupply:
              type: object
              required: [stateOfCharge, charging]
              properties:
                stateOfCharge: {type: number}
                charging: {type: boolean}
            operatingMode: {type: string}
            errors: {$ref: "#/components/schemas/errors"}
            safetyState:
              type: object
              required: [activeEmergencyStop, fieldViolation]
              properties:
                activeEmergencyStop: {type: string}
                fieldViolation: {type: boolean}
    poseMessage:
      description: The roompose pose message (design.md).
      type: object
      required: [sensor, seq, stamp, sensor_ts_ms, x, y, theta, covariance, quality, status,
                 room_id, matched_ratio, latency_ms]
      properties:
        sensor: {type: string}
        seq: {type: integer, minimum: 0}
        stamp:
          type: string
          format: date-time
          description: UTC ISO 8601 with `Z`, the instant of the scan's first beam.
        sensor_ts_ms: {type: integer, description: Device clock (ms) of the scan's first beam.}
        x: {type: [number, "null"], description: Room frame (m); null without a pose.}
        y: {type: [number, "null"]}
        theta: {type: [number, "null"], description: "Radians, (-pi, pi]."}
        covariance:
          type: [array, "null"]
          description: 3x3 over (x, y, theta), SI units.
          minItems: 3
          maxItems: 3
          items:
            type: array
            minItems: 3
            maxItems: 3
            items: {type: [number, "null"]}
        quality: {type: number, minimum: 0, maximum: 1}
        status: {type: string, enum: [initializing, tracking, coasting, relocalizing, lost, stale]}
        room_id: {type: [string, "null"], description: "Active room as `ID@VERSION`."}
        matched_ratio: {type: number, minimum: 0, maximum: 1}
        latency_ms: {type: [number, "null"]}
        reason: {type: string, description: Why the status is not tracking.}
        degenerate: {type: boolean}
        ambiguous: {type: boolean}
        device:
          type: object
          description: The NAV-350's own reflector pose when it sent one.
          properties:
            x: {type: [number, "null"]}
            y: {type: [number, "null"]}
            theta: {type: [number, "null"]}
            reflectors_used: {type: [integer, "null"]}
