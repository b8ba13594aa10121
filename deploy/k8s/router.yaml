# The Zenoh router every service connects to (tcp/zenoh-router:7447): authentication and access
# control from `proctor secure init` (router-secure.json5, credentials.txt in proctor-secrets).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenoh-router
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: zenoh-router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenoh-router}
    spec:
      containers:
        - name: zenoh-router
          image: eclipse/zenoh:1.10.2
          args: ["-c", "/etc/zenoh/secrets/router-secure.json5"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
          volumeMounts:
            - {name: secrets, mountPath: /etc/zenoh/secrets, readOnly: true}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 128Mi}
      volumes:
        - name: secrets
          secret:
            secretName: proctor-secrets
            items:
              - {key: router-secure.json5, path: router-secure.json5}
              - {key: credentials.txt, path: credentials.txt}
---
apiVersion: v1
kind: Service
metadata:
  name: zenoh-router
spec:
  selector: {app.kubernetes.io/name: zenoh-router}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
