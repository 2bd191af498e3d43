# corridor-gcs on one Zenoh network: a zenohd router, the service, planner nodes and a
# simulated fleet (three PX4-like autopilots; point mission links at udpout:fleet:14540..14542).
#
#   GCS_API_TOKEN=$(openssl rand -hex 16) docker compose up --build --scale planner=2
#
# HTTP on 127.0.0.1:8080 of the host; Zenoh clients connect to tcp/127.0.0.1:7447 (the router).
# Every Zenoh submission or plan query must carry the token in its attachment ({"token": ...}).
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:8000/@/local/router || exit 1"]
      interval: 10s
      timeout: 3s
      retries: 5

  gcs:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "serve", "--host", "0.0.0.0", "--port", "8080",
              "--data-dir", "/data", "--zenoh-connect", "tcp/zenohd:7447"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_WORKERS: ${GCS_WORKERS:-0}
      GCS_PLAN_TIMEOUT_S: ${GCS_PLAN_TIMEOUT_S:-120}
      # stored missions also go to the planner nodes below (each seen by its liveliness token)
      GCS_REMOTE_PLANNERS: "true"
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - gcs-data:/data
    depends_on:
      zenohd:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 3

  planner:
    build: .
    restart: unless-stopped
    command: ["python", "-m", "gcs_service", "worker", "--zenoh-connect", "tcp/zenohd:7447"]
    environment:
      GCS_API_TOKEN: ${GCS_API_TOKEN:?set GCS_API_TOKEN to a random secret}
      GCS_WORKERS: ${GCS_PLANNER_WORKERS:-0}
    depends_on:
      zenohd:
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
