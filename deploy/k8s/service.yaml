apiVersion: v1
kind: Service
metadata:
  name: roompose
spec:
  selector: {app: roompose}
  ports:
    - {name: http, port: 8350, targetPort: http}
