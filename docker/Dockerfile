# varstudy CPU worker (also the Ray head): the project, Mesa's software OpenGL for dm-control, Ray.
# Same install as scripts/setup.sh: Debian's Mesa libraries, the pinned torch, then the project.
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    MUJOCO_GL=egl \
    RAY_USAGE_STATS_ENABLED=0 \
    PYTHONUNBUFFERED=1

RUN apt-get update -qq \
 && apt-get install -y -qq --no-install-recommends libosmesa6 libegl1 libgl1 libglfw3 libegl-mesa0 git \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/varstudy
# CPU wheel of torch first (the default index would pull CUDA libraries a CPU worker does not need)
RUN pip install -q "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY varstudy ./varstudy
COPY migrations ./migrations
COPY data ./data
COPY experiments.yaml ./
# editable with the dev extras, as scripts/setup.sh (pyproject maps varstudy.migrations onto migrations/);
# tests/test_docker.py checks that every COPY source exists and that these installs match setup.sh's
RUN pip install -q -e ".[dev]"
ARG CODE_VERSION=unknown
ENV VARSTUDY_CODE_VERSION=${CODE_VERSION}

# shared volumes: the artifacts root (checkpoints, logs) and, for SQLite, the database's folder
VOLUME ["/data"]
ENV VARSTUDY_DB=sqlite:////data/varstudy.db
CMD ["varstudy", "--help"]
