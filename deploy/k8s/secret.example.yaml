# Not applied by the kustomization: create the real Secret yourself (see kustomization.yaml).
apiVersion: v1
kind: Secret
metadata:
  name: roompose-secrets
type: Opaque
stringData:
  ROOMPOSE_AUTH__TOKENS: '{"change-me-operator": "operator", "change-me-viewer": "viewer"}'
  ROOMPOSE_DATABASE__URL: postgresql+asyncpg://roompose:change-me@postgres.example/roompose
