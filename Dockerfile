# corridor-gcs service image: `python -m gcs_service serve` (default) or `... worker`.
#
# Two stages: the build stage has a C compiler, installs the project into a virtual
# environment and compiles the planner's kernels ahead of time (`python -m
# planning_core.warmup`, a few minutes: it plans once with numba's JIT, builds
# planning_core/_kernels_aot*.so and checks it gives the same plan); the runtime stage copies
# that environment without the compiler, so the first plan of every process is as fast as any
# other and numba never compiles at run time.
FROM python:3.11-slim AS build

RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY planning_core ./planning_core
COPY gcs_service ./gcs_service
COPY sim_bridge ./sim_bridge
COPY corridor_gcs ./corridor_gcs
COPY mavlink_edge ./mavlink_edge
# the warm-up runs outside /src, so that it imports (and builds the kernels into) the installed
# package, not the source copy
RUN python -m venv /opt/venv \
    && /opt/venv/bin/pip install --no-cache-dir . \
    && cd /tmp \
    && /opt/venv/bin/python -m planning_core.warmup \
    && /opt/venv/bin/python -c "import sys; from planning_core import _jit; \
print('kernels:', _jit.AOT_STATE); sys.exit(_jit.AOT_STATE != 'loaded')"

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    GCS_DATA_DIR=/data \
    PATH=/opt/venv/bin:$PATH

COPY --from=build /opt/venv /opt/venv
WORKDIR /app
RUN useradd --system --uid 10001 --home-dir /app gcs \
    && mkdir -p /data && chown gcs /data

USER gcs
VOLUME ["/data"]
EXPOSE 8080

# Ready = database open, planner workers warm, Zenoh session up.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"

# Binding 0.0.0.0 requires GCS_API_TOKEN (the service refuses to start otherwise).
CMD ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080", "--data-dir", "/data"]
