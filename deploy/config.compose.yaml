# The compose file's configuration (deploy/docker-compose.yml): the database, broker and
# tokens come from its environment. The sensor is the compose file's emulated NAV-350; put
# your devices here (one entry per vehicle, see deploy/config.example.yaml).
#
# No room is active at first. Store one and activate it, e.g. the emulator's hall:
#   roompose sim --scene paper --trajectory static:1 --output /tmp/x.cola --truth /tmp/t.jsonl --room paper.json
#   curl -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/json' \
#        --data @paper.json http://127.0.0.1:8350/api/v1/rooms            # -> {"ref": "paper@1", ...}
#   curl -X PUT -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/json' \
#        --data '{"room_id": "paper@1"}' http://127.0.0.1:8350/api/v1/sensors/fl-07/room
http: {port: 8350}
sensors:
  - id: fl-07
    host: emulator
    port: 2111
    dialect: auto
    vda5050: {manufacturer: Acme, serial_number: FL-07, version: "2.1"}
emulate: false
