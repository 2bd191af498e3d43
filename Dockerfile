# corridor-gcs service image: `python -m gcs_service serve` (default) or `... worker`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    GCS_DATA_DIR=/data

WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY planning_core ./planning_core
COPY gcs_service ./gcs_service
COPY sim_bridge ./sim_bridge
COPY corridor_gcs ./corridor_gcs
COPY mavlink_edge ./mavlink_edge
RUN pip install --no-cache-dir . \
    && useradd --system --uid 10001 --home-dir /app gcs \
    && mkdir -p /data && chown gcs /data

USER gcs
VOLUME ["/data"]
EXPOSE 8080

# Ready = database open, planner workers warm, Zenoh session up.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"

# Binding 0.0.0.0 requires GCS_API_TOKEN (the service refuses to start otherwise).
CMD ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080", "--data-dir", "/data"]
