apiVersion: v1
kind: ConfigMap
metadata:
  name: roompose-config
data:
  # Every replica gets the same file: all sensors of the site. The database URL and the tokens
  # come from the Secret (environment variables override the file).
  config.yaml: |
    http: {host: 0.0.0.0, port: 8350}
    mqtt: {url: "mqtt://mqtt.example:1883"}
    cluster: {lease_s: 3.0, renew_every_s: 0.5, fence_margin_s: 0.75}
    pipeline: {workers: 2}
    sensors:
      - {id: fl-01, host: 10.0.0.101, port: 2111, room: hall-a}
      - {id: fl-02, host: 10.0.0.102, port: 2111, room: hall-a}
