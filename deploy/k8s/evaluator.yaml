# The evaluator: evaluates each new policy; metrics.jsonl, learning_curve.png and the TensorBoard
# event files on its volume.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: evaluator-runs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 1Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: evaluator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: evaluator}
    spec:
      containers:
        - name: evaluator
          image: proctor
          command: ["proctor", "evaluator", "--run-dir", "/runs/evaluator"]
          envFrom:
            - configMapRef: {name: proctor-run}
          env:
            - {name: PROCTOR_ROUTER, value: "tcp/zenoh-router:7447"}
            - {name: PROCTOR_ZENOH_USER, value: evaluator}
            - {name: PROCTOR_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh_password}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: password, mountPath: /run/secrets, readOnly: true}
          resources:
            requests: {cpu: "1", memory: 1Gi}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: evaluator-runs}
        - name: password
          secret:
            secretName: proctor-secrets
            items:
              - {key: evaluator.password, path: zenoh_password}
