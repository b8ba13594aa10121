# The actors: a StatefulSet, so each pod has a stable name (actor-0, actor-1, ...) that is its actor
# id, and its own volume for its transition stream (kept until the learner acknowledges it, across
# restarts). Scale with `kubectl -n proctor scale statefulset/actor --replicas N`.
apiVersion: v1
kind: Service
metadata:
  name: actor  # the StatefulSet's governing (headless) service; actors listen on nothing
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: actor}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: actor
spec:
  serviceName: actor
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app.kubernetes.io/name: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: actor}
    spec:
      containers:
        - name: actor
          image: proctor
          command: ["proctor", "actor", "--actor-id", "$(POD_NAME)", "--run-dir", "/runs/actors/{actor_id}",
                    "--flow-control"]
          envFrom:
            - configMapRef: {name: proctor-run}
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef: {fieldPath: metadata.name}
            - {name: PROCTOR_ROUTER, value: "tcp/zenoh-router:7447"}
            - {name: PROCTOR_ZENOH_USER, value: actor}
            - {name: PROCTOR_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh_password}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: password, mountPath: /run/secrets, readOnly: true}
          resources:
            requests: {cpu: "1", memory: 1Gi}
      volumes:
        - name: password
          secret:
            secretName: proctor-secrets
            items:
              - {key: actor.password, path: zenoh_password}
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 2Gi}
