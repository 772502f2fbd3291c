# A Ray head and N CPU workers sharing the artifacts volume (and the database: PostgreSQL here, since
# several containers reach it; SQLite on a shared volume works only while one scheduler writes).
#
#   docker compose -f docker/compose.yaml up -d --scale worker=4
#   docker compose -f docker/compose.yaml exec head \
#       varstudy submit experiments.yaml --study main --obs states --address auto --artifacts /data/artifacts
#   docker compose -f docker/compose.yaml exec head varstudy status main
#
# For GPU workers build docker/Dockerfile.cuda and give the worker service `gpus: all`.
x-varstudy: &varstudy
  build: {context: .., dockerfile: docker/Dockerfile}
  image: varstudy:cpu
  environment:
    VARSTUDY_DB: postgresql+psycopg://varstudy@db:5432/varstudy
    MUJOCO_GL: egl
    RAY_USAGE_STATS_ENABLED: "0"
  volumes: [data:/data]
  shm_size: 2gb  # Ray's object store lives in /dev/shm

services:
  db:
    image: postgres:16
    environment: {POSTGRES_USER: varstudy, POSTGRES_DB: varstudy, POSTGRES_HOST_AUTH_METHOD: trust}
    volumes: [pg:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "varstudy"], interval: 2s, retries: 30}

  head:
    <<: *varstudy
    command: >
      bash -c "varstudy db upgrade &&
               ray start --head --port=6379 --num-cpus=0 --include-dashboard=false --block"
    depends_on: {db: {condition: service_healthy}}

  worker:
    <<: *varstudy
    command: ray start --address=head:6379 --block
    depends_on: [head]
    deploy: {replicas: 2}

volumes:
  data: {}
  pg: {}
