apiVersion: apps/v1
kind: Deployment
metadata:
  name: roompose
spec:
  replicas: 3
  selector:
    matchLabels: {app: roompose}
  strategy:
    # One replica at a time: its sensors move to the others (within a lease) and come back.
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 1, maxSurge: 1}
  template:
    metadata:
      labels: {app: roompose}
    spec:
      terminationGracePeriodSeconds: 20
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: {app: roompose}
      containers:
        - name: roompose
          image: roompose:latest
          args: ["serve", "--config", "/etc/roompose/config.yaml"]
          ports:
            - {name: http, containerPort: 8350}
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            - name: POD_IP
              valueFrom: {fieldRef: {fieldPath: status.podIP}}
            # The lease owner's name and the address the others forward commands to.
            - {name: ROOMPOSE_CLUSTER__INSTANCE_ID, value: "$(POD_NAME)"}
            - {name: ROOMPOSE_CLUSTER__ADVERTISE_URL, value: "http://$(POD_IP):8350"}
          envFrom:
            - secretRef: {name: roompose-secrets}
          volumeMounts:
            - {name: config, mountPath: /etc/roompose, readOnly: true}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet: {path: /livez, port: http}
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {memory: 1Gi}
      volumes:
        - name: config
          configMap: {name: roompose-config}
