# Several stations and planner nodes on one Zenoh router (README "Several stations"): a
# self-contained shape, started with this file alone.
#
#   GCS_API_TOKEN=$(openssl rand -hex 16) GCS_PLANNER_TOKEN=$(openssl rand -hex 16) \
#   GCS_STATION_TOKEN=$(openssl rand -hex 16) GCS_DB_PASSWORD=$(openssl rand -hex 16) \
#       docker compose -f docker-compose.router.yml up --build --scale planner=2
#
# The router (`python -m gcs_service router`) is the one Zenoh listener, on 127.0.0.1:7447 of
# the host; it admits Zenoh user "station" with GCS_STATION_TOKEN (gcs, gcs2), "planner" with
# GCS_PLANNER_TOKEN (the planner nodes) and "client" with GCS_API_TOKEN (your Zenoh clients,
# in client mode), and nobody else. Both stations and every planner node connect to it in Zenoh
# client mode; the stations share one PostgreSQL database (one airspace, leases, takeover) and
# hand their missions to every planner node, each mission planned once. HTTP: gcs on
# 127.0.0.1:8080, gcs2 on 127.0.0.1:8081. The simulated fleet answers both stations.
services:
  router:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "router", "--zenoh-listen", "tcp/0.0.0.0:7447",
              "--health-file", "/tmp/router.alive"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_STATION_TOKEN: ${GCS_STATION_TOKEN:?set GCS_STATION_TOKEN to a third random secret}
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      # no HTTP on the router: it touches its health file every 5 s while its session is open
      test: ["CMD", "python", "-c", "import sys; from gcs_service.__main__ import health_file_fresh; sys.exit(0 if health_file_fresh('/tmp/router.alive') else 1)"]
      interval: 10s
      timeout: 5s
      start_period: 20s
      retries: 3

  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: gcs
      POSTGRES_DB: gcs
      POSTGRES_PASSWORD: ${GCS_DB_PASSWORD:?set GCS_DB_PASSWORD to a random secret}
    volumes:
      - pg-data:/var/lib/postgresql/data
    healthcheck:
      # the server accepts connections to the gcs database
      test: ["CMD", "pg_isready", "-U", "gcs", "-d", "gcs", "-h", "127.0.0.1"]
      interval: 5s
      timeout: 3s
      start_period: 30s
      retries: 5

  gcs:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-mode", "client", "--zenoh-connect",
              "tcp/router:7447", "--instance", "gcs"]
    environment: &station-env
      # a station holds the API token and the station token, never the planner token
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_STATION_TOKEN: ${GCS_STATION_TOKEN:?set GCS_STATION_TOKEN to a third random secret}
      GCS_DATABASE_URL: postgresql://gcs:${GCS_DB_PASSWORD:?set GCS_DB_PASSWORD}@postgres:5432/gcs
      GCS_REMOTE_PLANNERS: "true"
      GCS_WORKERS: ${GCS_WORKERS:-1}
      GCS_LEASE_S: ${GCS_LEASE_S:-5}
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - gcs-data:/data
    depends_on: &station-deps
      router:
        condition: service_healthy
      postgres:
        condition: service_healthy
    healthcheck: &station-health
      # ready = the shared database answers, planner workers warm, Zenoh session up
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 3

  gcs2:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-mode", "client", "--zenoh-connect",
              "tcp/router:7447", "--instance", "gcs2"]
    environment: *station-env
    ports:
      - "127.0.0.1:8081:8080"
    volumes:
      - gcs2-data:/data
    depends_on: *station-deps
    healthcheck: *station-health

  planner:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "worker", "--zenoh-mode", "client",
              "--zenoh-connect", "tcp/router:7447", "--health-file", "/tmp/planner.alive"]
    environment:
      # the planner credential only: a planner node never holds the API or station token
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_WORKERS: ${GCS_PLANNER_WORKERS:-1}
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      # workers warm and Zenoh session up: the health file is fresh (see docker-compose.yml)
      test: ["CMD", "python", "-c", "import sys; from gcs_service.__main__ import health_file_fresh; sys.exit(0 if health_file_fresh('/tmp/planner.alive') else 1)"]
      interval: 10s
      timeout: 5s
      start_period: 120s
      retries: 3

  fleet:
    extends:
      file: docker-compose.yml
      service: fleet

volumes:
  gcs-data:
  gcs2-data:
  pg-data:
  fleet-logs:
