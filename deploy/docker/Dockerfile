# actseg daemon image. Build from the repository root (the build context is the whole repo):
#   docker build -f deploy/docker/Dockerfile -t actseg:0.1.0 .
# Run (see deploy/README.md for more):
#   docker run --rm -p 127.0.0.1:5555-5557:5555-5557 -p 127.0.0.1:9108:9108 -v actseg-state:/var/lib/actseg actseg:0.1.0

# --- Build stage: install the project and its wheels into a self-contained virtualenv -------------------------
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/actseg
WORKDIR /src
# Only what the package is built from, so that edits to tests/, bench/ or docs do not invalidate this layer.
COPY pyproject.toml setup.py README.md ./
COPY service ./service
COPY client ./client
COPY protocol ./protocol
# A regular (not editable) install: the image must not depend on /src. numpy, scipy, numba/llvmlite and pyzmq
# come as manylinux wheels, so no compiler is needed.
RUN /opt/actseg/bin/pip install . \
 && /opt/actseg/bin/actseg --help > /dev/null

# --- Runtime stage -------------------------------------------------------------------------------------------
FROM python:3.11-slim
# A fixed numeric uid/gid so that Kubernetes' runAsNonRoot can verify it and volume ownership is predictable.
RUN groupadd --system --gid 10001 actseg \
 && useradd --system --uid 10001 --gid 10001 --home-dir /var/lib/actseg --no-create-home \
            --shell /usr/sbin/nologin actseg \
 && install -d -o 10001 -g 10001 -m 0700 /var/lib/actseg \
 && install -d -o 10001 -g 10001 -m 0755 /var/cache/actseg
COPY --from=build /opt/actseg /opt/actseg
# Binds 0.0.0.0 (a container's loopback is unreachable from outside); mount another file here to change it.
COPY deploy/docker/actseg.toml /etc/actseg/actseg.toml

ENV PATH=/opt/actseg/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    OMP_NUM_THREADS=1 \
    NUMBA_CACHE_DIR=/var/cache/actseg/numba

USER 10001:10001
WORKDIR /var/lib/actseg
# Checkpoints: keep them on a volume so that a new container restores every stream.
VOLUME ["/var/lib/actseg"]
# ingest (ROUTER), publish (PUB), control (ROUTER), Prometheus metrics (HTTP).
EXPOSE 5555 5556 5557 9108

# The metrics endpoint answers only while the event loop runs. python:3.11-slim has no curl, Python does.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9108/metrics', timeout=2)"]

# SIGTERM starts the drain and final checkpoint; give it time: docker stop --time 30 (or --stop-timeout 30).
STOPSIGNAL SIGTERM
# Exec form: the daemon is PID 1 and receives SIGTERM itself (a shell form would swallow it).
ENTRYPOINT ["actseg", "serve"]
CMD ["--config", "/etc/actseg/actseg.toml"]
