# The learner: one replica (it owns the replay buffer, checkpoint and journal on its volume).
# Scheduled on a GPU node where the cluster has one (preferred, with the usual nvidia.com/gpu
# taint tolerated), anywhere otherwise. Its torch is the image's (CPU unless built with a CUDA
# TORCH_INDEX_URL) and it trains on the CPU unless PROCTOR_DEVICE=cuda is set (needs a CUDA torch).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-runs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 10Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  replicas: 1
  strategy: {type: Recreate}  # never two learners on one checkpoint
  selector:
    matchLabels: {app.kubernetes.io/name: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: learner}
    spec:
      affinity:
        nodeAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              preference:
                matchExpressions:
                  - {key: nvidia.com/gpu.present, operator: In, values: ["true"]}
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: learner
          image: proctor
          command: ["proctor", "learner", "--run-dir", "/runs/learner"]
          envFrom:
            - configMapRef: {name: proctor-run}
          env:
            - {name: PROCTOR_ROUTER, value: "tcp/zenoh-router:7447"}
            - {name: PROCTOR_ZENOH_USER, value: learner}
            - {name: PROCTOR_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh_password}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: password, mountPath: /run/secrets, readOnly: true}
          resources:
            requests: {cpu: "2", memory: 2Gi}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: learner-runs}
        - name: password
          secret:
            secretName: proctor-secrets
            items:
              - {key: learner.password, path: zenoh_password}
