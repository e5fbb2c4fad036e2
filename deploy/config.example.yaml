# roompose serve --config deploy/config.example.yaml
# Every key can also be set as an environment variable: ROOMPOSE_HTTP__PORT=8350, ...
http: {host: 127.0.0.1, port: 8350}
database: {url: "sqlite+aiosqlite:///data/roompose.db"}   # or postgresql+asyncpg://user@host/db
mqtt: {url: "mqtt://127.0.0.1:1883"}                       # remove to turn MQTT off
# auth: {tokens: {"change-me-operator": operator, "change-me-viewer": viewer}}
sensors:
  - id: fl-07
    host: 192.0.2.7          # the NAV-350's address (documentation range; put yours here)
    port: 2111
    dialect: auto            # auto | A | B
    room: hall-a             # stored room id to activate at start
    vda5050: {manufacturer: Acme, serial_number: FL-07, version: "2.1"}   # or "3.0"
emulate: false
