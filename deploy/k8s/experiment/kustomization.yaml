# `proctor experiment` cells as an indexed Job of the same image: `kubectl apply -k deploy/k8s/experiment`.
# Pod i runs cell i of the grid (`proctor experiment active-track --cell-index i`, the order of
# proctor/experiments.py::cells); results and run directories go to one ReadWriteMany volume, and
# `proctor experiment active-track --aggregate-only` there makes the table and plots afterwards.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: proctor
labels:
  - pairs: {app.kubernetes.io/part-of: proctor}
resources:
  - job.yaml
images:
  - name: proctor
    newName: proctor
    newTag: latest
