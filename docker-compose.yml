# corridor-gcs on one Zenoh network: the service, planner nodes and a simulated fleet (three
# PX4-like autopilots; point mission links at udpout:fleet:14540..14542).
#
#   GCS_API_TOKEN=$(openssl rand -hex 16) GCS_PLANNER_TOKEN=$(openssl rand -hex 16) \
#       docker compose up --build --scale planner=2
#
# HTTP on 127.0.0.1:8080 of the host; Zenoh clients connect to tcp/127.0.0.1:7447, the
# service's own listener, which admits only authenticated peers (Zenoh user-password): user
# "client" with GCS_API_TOKEN, user "planner" with GCS_PLANNER_TOKEN (the planner nodes below).
# Every Zenoh submission or plan query also carries the API token in its attachment.
services:
  gcs:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-listen", "tcp/0.0.0.0:7447"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_WORKERS: ${GCS_WORKERS:-0}
      GCS_PLAN_TIMEOUT_S: ${GCS_PLAN_TIMEOUT_S:-120}
      # stored missions also go to the planner nodes below (each seen by its liveliness token)
      GCS_REMOTE_PLANNERS: "true"
    ports:
      - "127.0.0.1:8080:8080"
      - "127.0.0.1:7447:7447"
    volumes:
      - gcs-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 3

  planner:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "worker", "--zenoh-connect", "tcp/gcs:7447"]
    environment:
      # the planner credential only: a planner node never holds the API token
      GCS_PLANNER_TOKEN: ${GCS_PLANNER_TOKEN:?set GCS_PLANNER_TOKEN to another random secret}
      GCS_WORKERS: ${GCS_PLANNER_WORKERS:-0}
    depends_on:
      gcs:
        condition: service_healthy
    healthcheck:
      # a planner node has no HTTP; it is healthy while its process runs
      test: ["CMD", "python", "-c", "import os; os.kill(1, 0)"]
      interval: 30s
      timeout: 3s

  fleet:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "sim_bridge", "fleet", "--vehicles", "3", "--base-port", "14540",
              "--host", "0.0.0.0", "--log-dir", "/data/flight"]
    volumes:
      - fleet-logs:/data
    healthcheck:
      # the simulator has no HTTP; it is healthy while its process runs
      test: ["CMD", "python", "-c", "import os; os.kill(1, 0)"]
      interval: 30s
      timeout: 3s

volumes:
  gcs-data:
  fleet-logs:
