# ScoutMap past one machine: two meshed zenohd routers, PostgreSQL, two fusion replicas, simulated scouts.
# The topology is deploy/topology.py's TOPOLOGY; `make cluster` runs the same processes without Docker, and
# tests/test_deployment.py checks that every command below is the one that description renders (with
# container addresses) and parses with the program's own parser. Host ports are make cluster's defaults.
#
# Scouts join the edge router, which dials the core router the replicas join (and redials after a lost
# link). Endpoints are explicit and multicast scouting is off: it does not cross the Docker bridge.
# `depends_on` only orders the starts; a client that finds its router not listening yet exits, and
# `restart: on-failure` starts it again.
# Dashboards: http://localhost:8000/ (fusion-1) and http://localhost:8001/ (fusion-2), the same map.
services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: scoutmap
      POSTGRES_PASSWORD: scoutmap
      POSTGRES_DB: scoutmap
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U scoutmap -d scoutmap"]
      interval: 2s
      timeout: 5s
      retries: 30
    volumes:
      - pg-data:/var/lib/postgresql/data

  router-core:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  router-edge:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/router-core:7447", "--no-multicast-scouting"]
    depends_on:
      router-core: {condition: service_started}
    ports:
      - "7448:7447"

  fusion-1:
    build: .
    restart: on-failure
    command: ["fusion-server", "--connect", "tcp/router-core:7447", "--http", "0.0.0.0:8000",
              "--db", "postgresql://scoutmap:scoutmap@postgres:5432/scoutmap", "--log-level", "warning"]
    depends_on:
      router-core: {condition: service_started}
      postgres: {condition: service_healthy}
    ports:
      - "8000:8000"

  fusion-2:
    build: .
    restart: on-failure
    command: ["fusion-server", "--connect", "tcp/router-core:7447", "--http", "0.0.0.0:8000",
              "--db", "postgresql://scoutmap:scoutmap@postgres:5432/scoutmap", "--log-level", "warning"]
    depends_on:
      router-core: {condition: service_started}
      postgres: {condition: service_healthy}
    ports:
      - "8001:8000"

  fleet:
    build: .
    restart: on-failure
    command: ["sim-fleet", "run", "--scouts", "3", "--terrain", "lunar:7", "--route", "direct",
              "--route", "via-a", "--route", "via-b", "--connect", "tcp/router-edge:7447",
              "--mission", "demo", "--duration-s", "150", "--out", "/runs"]
    depends_on:
      router-edge: {condition: service_started}
      fusion-1: {condition: service_started}
      fusion-2: {condition: service_started}
    volumes:
      - fleet-runs:/runs

volumes:
  pg-data:
  fleet-runs:
