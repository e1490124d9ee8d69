# The same services on several hosts, joined by a Zenoh router.
# Every process is configured through the settings of stack/settings.py (PIEZOLAB_*),
# exactly as `make run` configures them; tests/service/test_compose.py checks this file
# against the code (every command a real `piezolab` subcommand, every variable a setting).
# Services connect to the router in client mode; to put a stage on another host, run its
# container there with PIEZOLAB_ZENOH_CONNECT pointing at the router's host.
# The bus admits only sessions with the stack's credentials (services/bus/auth.py): every
# service mounts the data volume, whose bus-secret (one user:password line per role) the
# first to start generates; on another host, copy only the lines of the roles it runs (a
# stage host: the piezolab-stage line) into its data dir's bus-secret, mode 0600. The router
# enforces what each role may do (services/bus/access.py).
# Links are TLS: put ca.pem, router.pem and router.key (a certificate for the name "router"
# and for the router host's name or address, signed by ca.pem) in ./certs first;
# docs/architecture.md ("Several hosts") gives the openssl commands. This is the set-up
# tests/service/test_two_hosts.py runs across two network namespaces.
x-piezolab: &piezolab
  build: .
  image: piezolab:latest
  restart: unless-stopped

services:
  router:
    <<: *piezolab
    command: ["piezolab", "router"]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_BIND: "0.0.0.0"
      PIEZOLAB_ZENOH_PORT: "7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_BUS_TLS_CERT: "/certs/router.pem"
      PIEZOLAB_BUS_TLS_KEY: "/certs/router.key"
    ports:
      - "7447:7447"

  stage-xt1:
    <<: *piezolab
    command: ["piezolab", "stage"]
    depends_on: [router]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tls/router:7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_STAGE_ID: "xt1"
      PIEZOLAB_PLANT: "xt-stage"
      PIEZOLAB_SEED: "0"
      PIEZOLAB_WATCHDOG_MS: "50"

  stage-cc1:
    <<: *piezolab
    command: ["piezolab", "stage"]
    depends_on: [router]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    environment:
      PIEZOLAB_DATA_DIR: "/data"
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tls/router:7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_STAGE_ID: "cc1"
      PIEZOLAB_PLANT: "cc-actuator"

  ident:
    <<: *piezolab
    command: ["piezolab", "ident"]
    depends_on: [router]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tls/router:7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_IDENT_ID: "ident1"
      PIEZOLAB_DATA_DIR: "/data"

  control:
    <<: *piezolab
    command: ["piezolab", "control"]
    depends_on: [router]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tls/router:7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_CONTROL_ID: "control1"
      PIEZOLAB_DATA_DIR: "/data"

  backend:
    <<: *piezolab
    command: ["piezolab", "backend"]
    depends_on: [router]
    volumes: ["piezolab-data:/data", "./certs:/certs:ro"]
    ports:
      - "8600:8600"   # REST API and the browser console
      - "8601:8601"   # viser panels
    environment:
      PIEZOLAB_ZENOH_MODE: "client"
      PIEZOLAB_ZENOH_CONNECT: "tls/router:7447"
      PIEZOLAB_BUS_TLS_CA: "/certs/ca.pem"
      PIEZOLAB_BIND: "0.0.0.0"   # beyond loopback: mutating requests need the bearer token (in the data volume's api-token)
      PIEZOLAB_HTTP_PORT: "8600"
      PIEZOLAB_VISER_PORT: "8601"
      PIEZOLAB_DATA_DIR: "/data"

volumes:
  piezolab-data:
