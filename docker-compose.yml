# The same services on several hosts, joined by a Zenoh router.
# Every process is configured through the settings of services/settings.py (PIEZOLAB_*),
# exactly as `make run` configures them; tests/service/test_compose.py checks this file
# against the code (every command a real `piezolab` subcommand, every variable a setting).
# Services connect to the router in client mode; to put a stage on another host, run its
# container there with PIEZOLAB_ZENOH_CONNECT pointing at the router's host.
# The bus admits only sessions with the stack's credentials (services/bus/auth.py): every
# service mounts the data volume, whose bus-secret the first to start generates; on another
# host, copy that file into its data dir (or set PIEZOLAB_BUS_SECRET on every host).
x-piezolab: &piezolab
  build: .
  image: piezolab:latest
  restart: unless-stopped

services:
  router:
    <<: *piezolab
    command: ["piezolab", "router"]
    volumes: ["piezolab-data:/data"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_BIND: "0.0.0.0"
      PIEZOLAB_ZENOH_PORT: "7447"
    ports:
      - "7447:7447"

  stage-xt1:
    <<: *piezolab
    command: ["piezolab", "stage"]
    depends_on: [router]
    volumes: ["piezolab-data:/data"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tcp/router:7447"
      PIEZOLAB_STAGE_ID: "xt1"
      PIEZOLAB_PLANT: "xt-stage"
      PIEZOLAB_SEED: "0"
      PIEZOLAB_WATCHDOG_MS: "50"

  stage-cc1:
    <<: *piezolab
    command: ["piezolab", "stage"]
    depends_on: [router]
    volumes: ["piezolab-data:/data"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tcp/router:7447"
      PIEZOLAB_STAGE_ID: "cc1"
      PIEZOLAB_PLANT: "cc-actuator"

  ident:
    <<: *piezolab
    command: ["piezolab", "ident"]
    depends_on: [router]
    volumes: ["piezolab-data:/data"]
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tcp/router:7447"
      PIEZOLAB_IDENT_ID: "ident1"
      PIEZOLAB_DATA_DIR: "/data"

  control:
    <<: *piezolab
    command: ["piezolab", "control"]
    depends_on: [router]
    volumes: ["piezolab-data:/data"]
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tcp/router:7447"
      PIEZOLAB_CONTROL_ID: "control1"
      PIEZOLAB_DATA_DIR: "/data"

  backend:
    <<: *piezolab
    command: ["piezolab", "backend"]
    depends_on: [router]
    volumes: ["piezolab-data:/data"]
    ports:
      - "8600:8600"   # REST API and the browser console
      - "8601:8601"   # viser panels
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tcp/router:7447"
      PIEZOLAB_BIND: "0.0.0.0"   # beyond loopback: mutating requests need the bearer token (printed on first start)
      PIEZOLAB_HTTP_PORT: "8600"
      PIEZOLAB_VISER_PORT: "8601"
      PIEZOLAB_DATA_DIR: "/data"

volumes:
  piezolab-data:
