# The supervisor: leases, the safety oracle and the intervention budget; one replica, its durable
# state (interventions.jsonl, supervisor-state.jsonl) on its volume.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: supervisor-runs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 1Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: supervisor
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: supervisor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: supervisor}
    spec:
      containers:
        - name: supervisor
          image: proctor
          command: ["proctor", "supervisor", "--run-dir", "/runs/supervisor"]
          envFrom:
            - configMapRef: {name: proctor-run}
          env:
            - {name: PROCTOR_ROUTER, value: "tcp/zenoh-router:7447"}
            - {name: PROCTOR_ZENOH_USER, value: supervisor}
            - {name: PROCTOR_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh_password}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: password, mountPath: /run/secrets, readOnly: true}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: supervisor-runs}
        - name: password
          secret:
            secretName: proctor-secrets
            items:
              - {key: supervisor.password, path: zenoh_password}
