# The ActiveTrack protocol (Fig. 5/6): 12 cells (sac x 3 seeds, hi_sac/ia_sac/gail_sac x budget 500
# x 3 seeds), one pod each, two at a time. A cell that is stopped resumes from its checkpoint when
# its pod is retried. Every cell's run directory holds its TensorBoard event files:
# `tensorboard --logdir /data/runs/experiments` on the volume compares seeds and methods.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: experiment-data
spec:
  accessModes: [ReadWriteMany]  # every cell's pod writes here at once
  resources:
    requests: {storage: 20Gi}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: experiment-active-track
spec:
  completionMode: Indexed
  completions: 12
  parallelism: 2
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels: {app.kubernetes.io/name: experiment-active-track}
    spec:
      restartPolicy: Never
      containers:
        - name: cell
          image: proctor
          command: ["proctor", "experiment", "active-track", "--cell-index", "$(CELL_INDEX)", "--jobs", "1",
                    "--results", "/data/results", "--runs", "/data/runs"]
          env:
            - name: CELL_INDEX
              valueFrom:
                fieldRef: {fieldPath: "metadata.annotations['batch.kubernetes.io/job-completion-index']"}
            - {name: OMP_NUM_THREADS, value: "1"}
          volumeMounts:
            - {name: data, mountPath: /data}
          resources:
            requests: {cpu: "1", memory: 2Gi}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: experiment-data}
