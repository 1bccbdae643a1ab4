# syntax=docker/dockerfile:1
# octscan service: the REST API (port 8000) and the 3D view (port 8081, service.viser_port),
# reaching the robot's bridge through a zenoh router in client mode.
#
# Build from the repository root (the build context):
#   docker build -f docker/service.Dockerfile -t octscan-service .
# Run: docker/compose.yaml, or docker/README.md for a service alone against a robot's router.
FROM python:3.11-slim-bookworm

# The zenoh version, the same for the Python binding here and the router image (compose.yaml).
ARG ZENOH_VERSION=1.10.2
ARG OCTSCAN_UID=1000

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PATH=/opt/venv/bin:$PATH \
    NUMBA_CACHE_DIR=/var/cache/octscan/numba

# No apt packages: every dependency installs as a manylinux wheel that needs only glibc,
# libgcc, libstdc++ and zlib, all in the slim image (opencv-python-headless needs no libGL or
# glib). The virtual environment is root's; the user can write only its numba cache and /data.
RUN useradd --create-home --uid "${OCTSCAN_UID}" --shell /usr/sbin/nologin octscan \
 && python -m venv /opt/venv \
 && mkdir -p /data/scans "${NUMBA_CACHE_DIR}" \
 && chown octscan:octscan /data/scans "${NUMBA_CACHE_DIR}"

WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend backend
COPY configs configs
COPY shared shared
RUN pip install --upgrade pip \
 && pip install . "eclipse-zenoh==${ZENOH_VERSION}"

USER octscan
# Compile the controller's numba kernel into the cache once (as scripts/bootstrap.sh does).
# numba's cache is specific to the CPU: a host of another CPU compiles again at the first scan.
RUN python -c "from octscan.control.polish import warm_up; warm_up()"

EXPOSE 8000 8081
VOLUME ["/data/scans"]

# Liveness: /healthz answers 200 without a token while the web process serves (no data; the
# bridge's and the controller's state are /api/status's, which needs a token). The service opens
# its zenoh session before it listens, and that waits for the router.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
  CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"]

# 0.0.0.0: a container's port is reachable only through an interface other than its own
# loopback; outside containers service.host stays 127.0.0.1. Publish the ports on the host's
# loopback (compose.yaml: "127.0.0.1:8000:8000"). --config names the file explicitly: an
# installed package does not find the repository's configs/ by itself.
# Arguments given to `docker run IMAGE ...` or compose's `command:` are appended: a later
# --set of the same key wins.
ENTRYPOINT ["octscan", "serve", "--config", "/app/configs/default.yaml", "--host", "0.0.0.0", \
            "--set", "bridge.zenoh_config=/app/configs/zenoh/backend-client.json5", \
            "--set", "service.recordings_dir=/data/scans"]
