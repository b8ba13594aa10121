# Proctor on one machine or a cluster. `docker compose up` runs these services in containers with the
# eclipse/zenoh router; `proctor up` runs the same commands as local processes with an embedded
# router (it starts the services below except zenoh-router, replicates actor-* with --actors N, and
# sets the ${PROCTOR_*} variables from its flags). Variables and their defaults:
#   PROCTOR_TASK (active_track), PROCTOR_METHOD (gail_sac), PROCTOR_STEPS (10000), PROCTOR_SEED (0),
#   PROCTOR_BUDGET (500), PROCTOR_RUN_DIR (/runs), PROCTOR_PREFIX (proctor),
#   PROCTOR_CONTROL_PERIOD (0.05: seconds per actor step while a person's station drives or watches
#   it; 0: never paced), PROCTOR_FRAMES (on: actors render camera frames while a station's --view or
#   another viewer subscribes; off: never).
# Security: the router authenticates every service (user/password) and applies an access-control
# list (only stations command actors, only the supervisor controls them, only the learner publishes
# weights). Make the credentials first, once: `proctor secure init --dir deploy/secrets` (nothing
# secret is committed). For a local experiment without it, set
# PROCTOR_ROUTER_CONFIG=/etc/zenoh/router.json5 (`proctor up --insecure` is the local equivalent).
x-proctor-env: &proctor-env
  PROCTOR_ROUTER: tcp/zenoh-router:7447
  PROCTOR_PREFIX: ${PROCTOR_PREFIX:-proctor}

x-proctor-service: &proctor-service
  image: proctor:latest
  build: .
  depends_on: [zenoh-router]
  restart: on-failure

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    restart: on-failure
    command: ["-c", "${PROCTOR_ROUTER_CONFIG:-/etc/zenoh/secrets/router-secure.json5}"]
    volumes: ["./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro", "./deploy/secrets:/etc/zenoh/secrets:ro"]
    ports: ["7447:7447/tcp"]

  learner:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: learner, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/learner.password:/run/secrets/zenoh_password:ro"]
    command: ["proctor", "learner", "--task", "${PROCTOR_TASK:-active_track}", "--method", "${PROCTOR_METHOD:-gail_sac}",
              "--steps", "${PROCTOR_STEPS:-10000}", "--seed", "${PROCTOR_SEED:-0}", "--run-dir", "${PROCTOR_RUN_DIR:-/runs}/learner"]

  actor-0:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: actor, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/actor.password:/run/secrets/zenoh_password:ro"]
    command: ["proctor", "actor", "--actor-id", "actor-0", "--task", "${PROCTOR_TASK:-active_track}", "--seed", "${PROCTOR_SEED:-0}",
              "--run-dir", "${PROCTOR_RUN_DIR:-/runs}/actors/{actor_id}",
              "--flow-control", "--control-period", "${PROCTOR_CONTROL_PERIOD:-0.05}", "--frames", "${PROCTOR_FRAMES:-on}"]

  actor-1:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: actor, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/actor.password:/run/secrets/zenoh_password:ro"]
    command: ["proctor", "actor", "--actor-id", "actor-1", "--task", "${PROCTOR_TASK:-active_track}", "--seed", "${PROCTOR_SEED:-0}",
              "--run-dir", "${PROCTOR_RUN_DIR:-/runs}/actors/{actor_id}",
              "--flow-control", "--control-period", "${PROCTOR_CONTROL_PERIOD:-0.05}", "--frames", "${PROCTOR_FRAMES:-on}"]

  supervisor:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: supervisor, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/supervisor.password:/run/secrets/zenoh_password:ro"]
    command: ["proctor", "supervisor", "--task", "${PROCTOR_TASK:-active_track}", "--method", "${PROCTOR_METHOD:-gail_sac}",
              "--budget", "${PROCTOR_BUDGET:-500}",
              "--total-steps", "${PROCTOR_STEPS:-10000}", "--run-dir", "${PROCTOR_RUN_DIR:-/runs}/supervisor"]

  evaluator:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: evaluator, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/evaluator.password:/run/secrets/zenoh_password:ro"]
    command: ["proctor", "evaluator", "--task", "${PROCTOR_TASK:-active_track}", "--until-env-steps", "${PROCTOR_STEPS:-10000}",
              "--run-dir", "${PROCTOR_RUN_DIR:-/runs}/evaluator"]

  station:
    <<: *proctor-service
    environment: {<<: *proctor-env, PROCTOR_ZENOH_USER: station, PROCTOR_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_password}
    volumes: ["./runs:/runs", "./deploy/secrets/station.password:/run/secrets/zenoh_password:ro"]
    restart: "no"
    command: ["proctor", "attach", "--actor", "actor-0", "--device", "scripted", "--station-id", "scripted-station",
              "--steps", "100", "--start-delay", "5"]
