# A fleet setup: roompose with a shared PostgreSQL store, a Mosquitto broker and, until real
# NAV-350s are configured, an emulated one (the same image, `roompose emulate`).
#
#   export ROOMPOSE_AUTH__TOKENS='{"<operator secret>": "operator", "<viewer secret>": "viewer"}'
#   docker compose -f deploy/docker-compose.yml up -d
#
# Compose refuses to start without ROOMPOSE_AUTH__TOKENS (the service listens beyond loopback
# inside its container), and publishes the HTTP port on the host's loopback only; change
# ROOMPOSE_PUBLISH to e.g. 0.0.0.0 to reach it from the site network.
services:
  roompose:
    build: ..
    restart: unless-stopped
    ports: ["${ROOMPOSE_PUBLISH:-127.0.0.1}:8350:8350"]
    environment:
      ROOMPOSE_DATABASE__URL: postgresql+asyncpg://roompose:${POSTGRES_PASSWORD:-roompose}@postgres/roompose
      ROOMPOSE_MQTT__URL: mqtt://mosquitto:1883
      ROOMPOSE_AUTH__TOKENS: ${ROOMPOSE_AUTH__TOKENS:?set ROOMPOSE_AUTH__TOKENS to a JSON object of secret -> operator|viewer}
    volumes: ["./config.compose.yaml:/etc/roompose/config.yaml:ro"]
    command: ["serve", "--config", "/etc/roompose/config.yaml"]
    depends_on:
      postgres: {condition: service_healthy}
      mosquitto: {condition: service_healthy}
      emulator: {condition: service_started}
  roompose-cluster:
    # Three instances sharing the sensors (leases in PostgreSQL, docs/scaling.md):
    #   docker compose -f deploy/docker-compose.yml --profile cluster up -d --scale roompose=0
    # Each replica's HTTP port is published on 8351-8353 (any of them answers for every sensor).
    profiles: ["cluster"]
    build: ..
    restart: unless-stopped
    deploy: {replicas: 3}
    ports: ["${ROOMPOSE_PUBLISH:-127.0.0.1}:8351-8353:8350"]
    environment:
      ROOMPOSE_DATABASE__URL: postgresql+asyncpg://roompose:${POSTGRES_PASSWORD:-roompose}@postgres/roompose
      ROOMPOSE_MQTT__URL: mqtt://mosquitto:1883
      ROOMPOSE_AUTH__TOKENS: ${ROOMPOSE_AUTH__TOKENS:?set ROOMPOSE_AUTH__TOKENS to a JSON object of secret -> operator|viewer}
      ROOMPOSE_CLUSTER__LEASE_S: "3.0"
    volumes: ["./config.compose.yaml:/etc/roompose/config.yaml:ro"]
    command: ["serve", "--config", "/etc/roompose/config.yaml"]
    depends_on:
      postgres: {condition: service_healthy}
      mosquitto: {condition: service_healthy}
      emulator: {condition: service_started}
  emulator:
    # Replace with your NAV-350s in config.compose.yaml (sensors[].host), then remove it.
    build: ..
    restart: unless-stopped
    command: ["emulate", "--scene", "paper", "--host", "0.0.0.0", "--port", "2111"]
    healthcheck:
      disable: true   # the image's HTTP probe is for `serve`
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: roompose
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-roompose}
      POSTGRES_DB: roompose
    volumes: ["pgdata:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "roompose", "-d", "roompose"]
      interval: 5s
      timeout: 3s
      retries: 10
  mosquitto:
    image: eclipse-mosquitto:2
    restart: unless-stopped
    command: ["mosquitto", "-c", "/mosquitto-no-auth.conf"]
    healthcheck:
      test: ["CMD", "mosquitto_sub", "-h", "127.0.0.1", "-t", "$$SYS/broker/uptime", "-C", "1", "-W", "3"]
      interval: 5s
      timeout: 5s
      retries: 10

volumes:
  pgdata:
