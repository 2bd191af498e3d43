# corridor-gcs on one Zenoh network: the service, planner nodes and a simulated fleet (three
# autopilots — PX4, PX4, ArduPilot — powered up on the ground under narrow_passage's starts,
# at its geodetic origin in Munich, so the built-in missions fly as they are; point mission
# links at udpout:fleet:14540..14542, system ids 1..3).
#
#   GCS_API_TOKEN=$(openssl rand -hex 16) GCS_PLANNER_TOKEN=$(openssl rand -hex 16) \
#       docker compose up --build --scale planner=2
#
# HTTP (the dashboard, /docs) on 127.0.0.1:8080 of the host; Zenoh clients connect to
# tcp/127.0.0.1:7447, the service's own listener, which admits only authenticated peers (Zenoh
# user-password): user "client" with GCS_API_TOKEN, user "planner" with GCS_PLANNER_TOKEN (the
# planner nodes below). Every Zenoh submission or plan query also carries the API token.
#
# Cores: each planner process plans one mission at a time on one core. The service keeps
# GCS_WORKERS (default 1) of its own and each planner node GCS_PLANNER_WORKERS (default 1), so
# `--scale planner=N` runs N + 1 planner processes in all: keep that at or below the cores.
services:
  gcs:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-listen", "tcp/0.0.0.0:7447"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_WORKERS: ${GCS_WORKERS:-1}
      GCS_PLAN_TIMEOUT_S: ${GCS_PLAN_TIMEOUT_S:-120}
      # stored missions also go to the planner nodes below (each seen by its liveliness token)
      GCS_REMOTE_PLANNERS: "true"
    ports:
      - "127.0.0.1:8080:8080"
      - "127.0.0.1:7447:7447"
    volumes:
      - gcs-data:/data
    healthcheck:
      # ready = database open, planner workers warm, Zenoh session up
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 3

  planner:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "worker", "--zenoh-connect", "tcp/gcs:7447",
              "--health-file", "/tmp/planner.alive"]
    environment:
      # the planner credential only: a planner node never holds the API token
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_WORKERS: ${GCS_PLANNER_WORKERS:-1}
    depends_on:
      gcs:
        condition: service_healthy
    healthcheck:
      # no HTTP on a planner node: it touches its health file every 5 s while its workers are
      # warm and its Zenoh session is up; stale for 15 s = unhealthy
      test: ["CMD", "python", "-c", "import sys; from gcs_service.__main__ import health_file_fresh; sys.exit(0 if health_file_fresh('/tmp/planner.alive') else 1)"]
      interval: 10s
      timeout: 5s
      start_period: 120s
      retries: 3

  fleet:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "sim_bridge", "fleet", "--homes-from", "narrow_passage",
              "--home-offset=-1,0.5", "--autopilot", "px4,px4,ardupilot", "--base-port", "14540",
              "--host", "0.0.0.0", "--log-dir", "/data/flight",
              "--health-file", "/tmp/fleet.alive"]
    volumes:
      - fleet-logs:/data
    healthcheck:
      # no HTTP in the simulator: it touches its health file while simulated time advances
      test: ["CMD", "python", "-c", "import sys; from gcs_service.__main__ import health_file_fresh; sys.exit(0 if health_file_fresh('/tmp/fleet.alive') else 1)"]
      interval: 10s
      timeout: 5s
      start_period: 20s
      retries: 3

volumes:
  gcs-data:
  fleet-logs:
