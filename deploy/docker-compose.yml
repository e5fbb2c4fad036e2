# A fleet setup: roompose with a shared PostgreSQL store and a Mosquitto broker.
services:
  roompose:
    build: ..
    ports: ["8350:8350"]
    environment:
      ROOMPOSE_DATABASE__URL: postgresql+asyncpg://roompose:roompose@postgres/roompose
      ROOMPOSE_MQTT__URL: mqtt://mosquitto:1883
      # The image listens on 0.0.0.0, which roompose refuses without tokens: set real secrets.
      ROOMPOSE_AUTH__TOKENS: '{"change-me-operator": "operator", "change-me-viewer": "viewer"}'
    volumes: ["./config.example.yaml:/etc/roompose/config.yaml:ro"]
    command: ["serve", "--config", "/etc/roompose/config.yaml"]
    depends_on: [postgres, mosquitto]
  postgres:
    image: postgres:16
    environment: {POSTGRES_USER: roompose, POSTGRES_PASSWORD: roompose, POSTGRES_DB: roompose}
  mosquitto:
    image: eclipse-mosquitto:2
    command: ["mosquitto", "-c", "/mosquitto-no-auth.conf"]
