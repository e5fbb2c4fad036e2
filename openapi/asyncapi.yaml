asyncapi: 3.0.0
info:
  title: roompose asynchronous API
  version: 0.1.0
  description: |
    Everything roompose sends and receives asynchronously: MQTT (VDA 5050 2.x visualization,
    instantActions with initPosition, an optional minimal state, roompose's own pose and
    status topics, and the odometry input topic) and the WebSocket pose stream of the HTTP service.

    Topic levels in braces are settings: `interface` (`mqtt.vda5050_interface`, default
    `uagv`), `major` (`mqtt.vda5050_major_version`, default `v2`), `manufacturer` and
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
      QoS 0, not retained. Off with `mqtt.publish.visualization: false`.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: &vdaParams
      interface: {$ref: "#/components/parameters/interface"}
      major: {$ref: "#/components/parameters/major"}
      manufacturer: {$ref: "#/components/parameters/manufacturer"}
      serial: {$ref: "#/components/parameters/serial"}
    messages:
      visualization: {$ref: "#/components/messages/visualization"}
    bindings:
      mqtt: {bindingVersion: 0.2.0}
  instantActions:
    address: "{interface}/{major}/{manufacturer}/{serial}/instantActions"
    title: VDA 5050 instantActions
    description: |
      Subscribed with QoS 1. `initPosition` sets the sensor's initial pose (and activates the
      stored room `mapId` names when it is not the active one); other actions are ignored;
      malformed messages are counted and skipped. Off with `mqtt.publish.instant_actions: false`.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *vdaParams
    messages:
      instantActions: {$ref: "#/components/messages/instantActions"}
  state:
    address: "{interface}/{major}/{manufacturer}/{serial}/state"
    title: VDA 5050 state (minimal, optional)
    description: |
      Off by default (the vehicle's own VDA 5050 adapter owns `state`). With
      `mqtt.publish.state: true`: at most `mqtt.state_max_hz` per sensor and after each
      initPosition. Carries `agvPosition` and the `actionStates` of initPosition; the other
      required fields are neutral placeholders. QoS 0, not retained.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *vdaParams
    messages:
      state: {$ref: "#/components/messages/state"}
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
      Retained, QoS 1. `online` on every (re)connect; `offline` on clean shutdown, and as the
      MQTT last will when the process dies or loses the broker.
    servers: [{$ref: "#/servers/broker"}, {$ref: "#/servers/broker-tls"}]
    parameters: *ownParams
    messages:
      status: {$ref: "#/components/messages/status"}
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
    messages: [{$ref: "#/channels/visualization/messages/visualization"}]
    bindings: {mqtt: {qos: 0, retain: false, bindingVersion: 0.2.0}}
  receiveInstantActions:
    action: receive
    channel: {$ref: "#/channels/instantActions"}
    messages: [{$ref: "#/channels/instantActions/messages/instantActions"}]
    bindings: {mqtt: {qos: 1, bindingVersion: 0.2.0}}
  sendState:
    action: send
    channel: {$ref: "#/channels/state"}
    messages: [{$ref: "#/channels/state/messages/state"}]
    bindings: {mqtt: {qos: 0, retain: false, bindingVersion: 0.2.0}}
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
    major: {description: "VDA 5050 major version (`mqtt.vda5050_major_version`).", default: v2}
    manufacturer: {description: "`sensors[].vda5050.manufacturer`.", default: roompose}
    serial: {description: "`sensors[].vda5050.serial_number` (default: the sensor id)."}
    prefix: {description: "`mqtt.roompose_prefix`.", default: roompose}
    sensor: {description: The sensor id.}

  messages:
    visualization:
      name: visualization
      contentType: application/json
      payload: {$ref: "#/components/schemas/visualization"}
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
    state:
      name: state
      contentType: application/json
      payload: {$ref: "#/components/schemas/state"}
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
        enum: [online, offline]

  schemas:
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
        version: {type: string, description: "`mqtt.vda5050_version` (default 2.1.0)."}
        manufacturer: {type: string}
        serialNumber: {type: string}
    agvPosition:
      type: object
      required: [x, y, theta, mapId, positionInitialized]
      properties:
        x: {type: number, description: Room frame, metres.}
        y: {type: number, description: Room frame, metres.}
        theta: {type: number, minimum: -3.141592653589793, maximum: 3.141592653589793}
        mapId: {type: string, description: "Active room as `ID@VERSION` (empty when none)."}
        positionInitialized: {type: boolean, description: "True while the status is `tracking`."}
        localizationScore: {type: number, minimum: 0, maximum: 1, description: The pose quality.}
        deviationRange:
          type: number
          minimum: 0
          description: 2 x the standard deviation along the major axis of the x/y covariance (m).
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
      description: VDA 5050 2.1.0 instantActions (only `initPosition` is acted upon).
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
              actionType: {type: string, description: "`initPosition`; others are ignored."}
              actionId: {type: string}
              blockingType: {type: string, enum: [NONE, SOFT, HARD]}
              actionParameters:
                type: array
                description: |
                  initPosition: `x`, `y`, `theta` (numbers or numeric strings, metres /
                  radians), optional `mapId` (stored room id, optionally `@VERSION`) and
                  `lastNodeId`.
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
            lastNodeSequenceId: {type: integer}
            nodeStates: {type: array, maxItems: 0}
            edgeStates: {type: array, maxItems: 0}
            driving: {type: boolean}
            agvPosition: {$ref: "#/components/schemas/agvPosition"}
            actionStates:
              type: array
              items:
                type: object
                required: [actionId, actionStatus]
                properties:
                  actionId: {type: string}
                  actionType: {type: string, const: initPosition}
                  actionStatus: {type: string, enum: [FINISHED, FAILED]}
                  resultDescription: {type: string}
            batteryState:
              type: object
              required: [batteryCharge, charging]
              properties:
                batteryCharge: {type: number}
                charging: {type: boolean}
            operatingMode: {type: string}
            errors: {type: array}
            safetyState:
              type: object
              required: [eStop, fieldViolation]
              properties:
                eStop: {type: string}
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
        status: {type: string, enum: [initializing, tracking, relocalizing, lost, stale]}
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
