# quill deployed: one Zenoh router (zenohd) and one container per service in client mode.
#   docker compose -f compose/docker-compose.yml up --build
# Data: DATA_DIR on the host (default ../../shared/data, i.e. ../shared/data beside the project) is
# mounted read-only at /data. Models and recordings live in named volumes. See README.md.
name: quill

x-quill-service: &quill-service
  image: quill:latest
  build:
    context: ..
    dockerfile: compose/Dockerfile
  depends_on:
    - router
  restart: unless-stopped
  init: true
  stop_grace_period: 30s
  environment: &quill-env
    QUILL_MODE: client
    QUILL_CONNECT: tcp/router:7447
    QUILL_CONNECT_TIMEOUT: "60"
    QUILL_MODEL_DIR: /models
    QUILL_RECORDINGS_DIR: /recordings
    QUILL_DATA: /data
    QUILL_LOG: warn

services:
  router:
    image: eclipse/zenoh:1.10.2  # keep in step with eclipse-zenoh in uv.lock
    command: ["--listen", "tcp/[::]:7447", "--no-multicast-scouting"]
    restart: unless-stopped
    init: true
    ports:
      - "7447:7447"

  learner:
    <<: *quill-service
    command: ["quill", "learner"]
    volumes:
      - models:/models
      - ${DATA_DIR:-../../shared/data}:/data:ro

  synthesizer:
    <<: *quill-service
    command: ["quill", "synthesizer"]
    volumes:
      - models:/models:ro  # only for /models/.keys/learner.pub, the key it trusts

  controller:
    <<: *quill-service
    command: ["quill", "controller"]

  recorder:
    <<: *quill-service
    command: ["quill", "recorder"]
    volumes:
      - recordings:/recordings

volumes:
  models:
  recordings:
