# syntax=docker/dockerfile:1
# octscan digital twin: `octscan bridge-sim`, the robot bridge of the simulated robot, joining a
# zenoh router in client mode. It listens on no port: it connects out to the router.
#
# Build from the repository root (the build context):
#   docker build -f docker/twin.Dockerfile -t octscan-twin .
FROM python:3.11-slim-bookworm

# The zenoh version, the same for the Python binding here and the router image (compose.yaml).
ARG ZENOH_VERSION=1.10.2
ARG OCTSCAN_UID=1000

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PATH=/opt/venv/bin:$PATH \
    NUMBA_CACHE_DIR=/var/cache/octscan/numba

# The same install as service.Dockerfile (no apt packages needed: see there).
RUN useradd --create-home --uid "${OCTSCAN_UID}" --shell /usr/sbin/nologin octscan \
 && python -m venv /opt/venv \
 && mkdir -p "${NUMBA_CACHE_DIR}" \
 && chown octscan:octscan "${NUMBA_CACHE_DIR}"

WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend backend
COPY configs configs
COPY shared shared
RUN pip install --upgrade pip \
 && pip install . "eclipse-zenoh==${ZENOH_VERSION}"

USER octscan
# Compile the renderer's numba kernels into the cache once: rendering the sample frames and
# B-scans runs them (otherwise the first camera frames wait for the compiler).
RUN octscan twin samples --out /tmp/twin-warm-up && rm -rf /tmp/twin-warm-up

# Real time by default; `--lockstep` or other --set arguments may be appended (a later --set of
# the same key wins). --config names the file explicitly: an installed package does not find
# the repository's configs/ by itself.
ENTRYPOINT ["octscan", "bridge-sim", "--config", "/app/configs/default.yaml", \
            "--set", "bridge.zenoh_config=/app/configs/zenoh/bridge-client.json5"]
