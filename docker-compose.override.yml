# Several stations, one airspace (README "Several stations"): `docker compose up` reads this
# file after docker-compose.yml. It adds a PostgreSQL server, points the `gcs` station at it
# and starts a second station, `gcs2`, on the same database: one ledger (a launch decides
# under the site's ledger lock), leases, and takeover of a dead station's flights.
#
#   GCS_API_TOKEN=$(openssl rand -hex 16) GCS_PLANNER_TOKEN=$(openssl rand -hex 16) \
#   GCS_DB_PASSWORD=$(openssl rand -hex 16) docker compose up --build
#
# gcs answers on 127.0.0.1:8080 (Zenoh 7447, with the planner nodes), gcs2 on 127.0.0.1:8081
# (Zenoh 7448, its own planner workers). The simulated fleet answers every ground station that
# talks to it, so both stations hear every vehicle. Use `-f docker-compose.yml` alone for the
# single-station shape on SQLite.
services:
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
    environment:
      GCS_DATABASE_URL: postgresql://gcs:${GCS_DB_PASSWORD:?set GCS_DB_PASSWORD}@postgres:5432/gcs
      GCS_INSTANCE: gcs
      GCS_LEASE_S: ${GCS_LEASE_S:-5}
    depends_on:
      postgres:
        condition: service_healthy

  gcs2:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-listen", "tcp/0.0.0.0:7447",
              "--instance", "gcs2"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_DATABASE_URL: postgresql://gcs:${GCS_DB_PASSWORD:?set GCS_DB_PASSWORD}@postgres:5432/gcs
      GCS_LEASE_S: ${GCS_LEASE_S:-5}
      GCS_WORKERS: ${GCS_WORKERS:-1}  # one planner process per container (scale out, not up)
    ports:
      - "127.0.0.1:8081:8080"
      - "127.0.0.1:7448:7447"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      # ready = the shared database answers, planner workers warm, Zenoh session up
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 3

volumes:
  pg-data:
