# quill deployed: one Zenoh router (zenohd) and one container per service in client mode, with
# TLS, user/password and the router's role access control (quill.access). First make the secrets:
#   uv run quill access pki compose/secrets --host router --host localhost --host 127.0.0.1
#   uv run quill access users compose/secrets
#   QUILL_LISTEN='tls/[::]:7447' QUILL_TLS_ROOT_CA=/secrets/ca.pem \
#     QUILL_TLS_CERT=/secrets/router.pem QUILL_TLS_KEY=/secrets/router-key.pem \
#     QUILL_AUTH_DICTIONARY=/secrets/users.txt \
#     uv run quill access router-config --out compose/secrets/router.json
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
    QUILL_CONNECT: tls/router:7447
    QUILL_CONNECT_TIMEOUT: "60"
    QUILL_TLS_ROOT_CA: /secrets/ca.pem
    QUILL_MODEL_DIR: /models
    QUILL_RECORDINGS_DIR: /recordings
    QUILL_DATA: /data
    QUILL_LOG: warn

services:
  router:
    image: eclipse/zenoh:1.10.2  # keep in step with eclipse-zenoh in uv.lock
    # router.json: listen on TLS, users.txt, access_control (quill access router-config)
    command: ["-c", "/secrets/router.json", "--listen", "tls/[::]:7447", "--no-multicast-scouting"]
    restart: unless-stopped
    init: true
    ports:
      - "7447:7447"
    volumes:
      - ./secrets/router.json:/secrets/router.json:ro
      - ./secrets/ca.pem:/secrets/ca.pem:ro
      - ./secrets/router.pem:/secrets/router.pem:ro
      - ./secrets/router-key.pem:/secrets/router-key.pem:ro
      - ./secrets/users.txt:/secrets/users.txt:ro

  learner:
    <<: *quill-service
    command: ["quill", "learner"]
    env_file: [secrets/learner.env]  # QUILL_USER=learner, QUILL_PASSWORD
    volumes:
      - models:/models
      - ${DATA_DIR:-../../shared/data}:/data:ro
      - ./secrets/ca.pem:/secrets/ca.pem:ro

  synthesizer:
    <<: *quill-service
    command: ["quill", "synthesizer"]
    env_file: [secrets/synthesizer.env]
    volumes:
      - ./secrets/ca.pem:/secrets/ca.pem:ro
      - models:/models:ro  # only for /models/.keys/learner.pub, the key it trusts

  synthesizer-2:  # a replica: both answer quill/synth, a client takes the first good reply
    <<: *quill-service
    command: ["quill", "synthesizer", "--name", "synthesizer-2"]
    env_file: [secrets/synthesizer.env]
    volumes:
      - ./secrets/ca.pem:/secrets/ca.pem:ro
      - models:/models:ro

  controller:
    <<: *quill-service
    command: ["quill", "controller"]
    env_file: [secrets/controller.env]
    volumes:
      - ./secrets/ca.pem:/secrets/ca.pem:ro

  recorder:
    <<: *quill-service
    command: ["quill", "recorder"]
    env_file: [secrets/recorder.env]
    volumes:
      - recordings:/recordings
      - ./secrets/ca.pem:/secrets/ca.pem:ro

  tablet:  # the tutor and replay pages; beyond loopback: HTTPS and a token (tablet.env)
    <<: *quill-service
    command: ["quill", "tablet", "--host", "0.0.0.0", "--cert", "/secrets/tablet.pem",
              "--key", "/secrets/tablet-key.pem"]
    env_file: [secrets/tablet.env]  # QUILL_USER=tablet, QUILL_PASSWORD, QUILL_TABLET_TOKEN
    ports:
      - "8470:8470"
    volumes:
      - recordings:/recordings:ro
      - ./secrets/ca.pem:/secrets/ca.pem:ro
      - ./secrets/router.pem:/secrets/tablet.pem:ro  # or a certificate of its own host name
      - ./secrets/router-key.pem:/secrets/tablet-key.pem:ro

volumes:
  models:
  recordings:
