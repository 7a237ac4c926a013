# The same system over a real zenohd router, for deployments past one machine.
# Scouts and fusion servers join through the router (explicit endpoints: multicast scouting does not
# cross the Docker bridge). The router's REST plugin, when enabled, listens on 8001 so that 8000 stays
# the fusion server's. Fusion can be sharded by tile key expressions by running more fusion services.
services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8001"]
    ports:
      - "7447:7447"
      - "8001:8001"

  fusion:
    build: .
    command: ["fusion-server", "--connect", "tcp/router:7447", "--http", "0.0.0.0:8000",
              "--db", "/data/scoutmap.sqlite"]
    depends_on: [router]
    ports:
      - "8000:8000"
    volumes:
      - fusion-data:/data

  fleet:
    build: .
    command: ["sim-fleet", "run", "--scouts", "3", "--terrain", "lunar:7", "--route", "direct",
              "--route", "via-a", "--route", "via-b", "--connect", "tcp/router:7447",
              "--mission", "demo", "--out", "/runs"]
    depends_on: [fusion]
    volumes:
      - fleet-runs:/runs

volumes:
  fusion-data:
  fleet-runs:
