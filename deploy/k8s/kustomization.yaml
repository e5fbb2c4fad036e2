# roompose on Kubernetes: N replicas on one external PostgreSQL and one external broker.
# Each sensor is polled by exactly one replica (leases in PostgreSQL, docs/scaling.md).
#
#   kubectl create secret generic roompose-secrets \
#     --from-literal=ROOMPOSE_AUTH__TOKENS='{"<operator secret>": "operator"}' \
#     --from-literal=ROOMPOSE_DATABASE__URL='postgresql+asyncpg://roompose:<pw>@db.example/roompose'
#   kubectl apply -k deploy/k8s
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs: {app.kubernetes.io/name: roompose}
    includeSelectors: false
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - pdb.yaml
