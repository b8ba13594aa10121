# Proctor on Kubernetes: `kubectl apply -k deploy/k8s` (docs/deploy.md). First, once:
#   proctor secure init --dir deploy/k8s/secrets
# (fresh passwords per user, the router's credentials and access control; kustomize turns them into
# the Secret proctor-secrets). Build and push the image of ../../Dockerfile and name it below.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: proctor
labels:
  - pairs: {app.kubernetes.io/part-of: proctor}
resources:
  - namespace.yaml
  - router.yaml
  - learner.yaml
  - actors.yaml
  - supervisor.yaml
  - evaluator.yaml
  - dashboard.yaml
images:
  - name: proctor  # every service but the router runs this image (../../Dockerfile)
    newName: proctor
    newTag: latest
configMapGenerator:
  # the run's settings: the ${PROCTOR_*} variables of compose.yaml; empty = the code's default
  - name: proctor-run
    literals:
      - PROCTOR_PREFIX=
      - PROCTOR_TASK=active_track
      - PROCTOR_METHOD=gail_sac
      - PROCTOR_STEPS=
      - PROCTOR_SEED=0
      - PROCTOR_BUDGET=
      - PROCTOR_DEMO_STEPS=
      - PROCTOR_CONTROL_PERIOD=
      - PROCTOR_FRAMES=
secretGenerator:
  - name: proctor-secrets
    files:
      - secrets/router-secure.json5
      - secrets/credentials.txt
      - secrets/learner.password
      - secrets/actor.password
      - secrets/supervisor.password
      - secrets/evaluator.password
      - secrets/dashboard.password
      - secrets/dashboard-web.password
      - secrets/station.password
