# The web dashboard (`proctor dashboard`): log in as researcher with dashboard-web.password.
# Reach it with `kubectl -n proctor port-forward service/dashboard 8080:8080`, or put an Ingress
# with TLS in front of the Service.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dashboard
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: dashboard}
  template:
    metadata:
      labels: {app.kubernetes.io/name: dashboard}
    spec:
      containers:
        - name: dashboard
          image: proctor
          command: ["proctor", "dashboard", "--listen", "0.0.0.0:8080"]
          envFrom:
            - configMapRef: {name: proctor-run}
          env:
            - {name: PROCTOR_ROUTER, value: "tcp/zenoh-router:7447"}
            - {name: PROCTOR_ZENOH_USER, value: dashboard}
            - {name: PROCTOR_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh_password}
            - {name: PROCTOR_DASHBOARD_PASSWORD_FILE, value: /run/secrets/dashboard_web_password}
          ports:
            - {name: http, containerPort: 8080, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: http}
            periodSeconds: 5
          volumeMounts:
            - {name: passwords, mountPath: /run/secrets, readOnly: true}
          resources:
            requests: {cpu: 250m, memory: 512Mi}
      volumes:
        - name: passwords
          secret:
            secretName: proctor-secrets
            items:
              - {key: dashboard.password, path: zenoh_password}
              - {key: dashboard-web.password, path: dashboard_web_password}
---
apiVersion: v1
kind: Service
metadata:
  name: dashboard
spec:
  selector: {app.kubernetes.io/name: dashboard}
  ports:
    - {name: http, port: 8080, targetPort: http, protocol: TCP}
