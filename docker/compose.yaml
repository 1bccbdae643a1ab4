# octscan in three containers: a zenoh router, the digital twin behind it, and the service.
#   docker compose -f docker/compose.yaml up --build
# then http://127.0.0.1:8000/docs on this host. Relative paths below are relative to this
# file's folder (docker/); the images are built from the repository root.
# ZENOH_VERSION (environment or docker/.env) sets the router image and the Python binding of
# both images together; OCTSCAN_ROUTER_PUBLISH sets where the router's port is published.
name: octscan

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    init: true
    # The image's entrypoint runs zenohd with these arguments. router.json5 listens on
    # tcp/0.0.0.0:7447 inside the container, with multicast scouting and gossip off.
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ../configs/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      # This host's loopback by default (a backend run on the host with
      # configs/zenoh/backend-client.json5 reaches it). On a robot PC whose router the
      # workstation must reach: OCTSCAN_ROUTER_PUBLISH=<robot-network address>:7447.
      # The router has no authentication: publish it on the robot's own network only.
      - "${OCTSCAN_ROUTER_PUBLISH:-127.0.0.1:7447}:7447"
    restart: unless-stopped

  twin:
    build:
      context: ..
      dockerfile: docker/twin.Dockerfile
      args:
        ZENOH_VERSION: ${ZENOH_VERSION:-1.10.2}
    image: octscan-twin
    init: true
    depends_on:
      - router
    volumes:
      # Connects to tcp/router:7447 (the repository's copy connects to 127.0.0.1).
      - ./zenoh/bridge-client.json5:/app/configs/zenoh/bridge-client.json5:ro
    restart: unless-stopped

  service:
    build:
      context: ..
      dockerfile: docker/service.Dockerfile
      args:
        ZENOH_VERSION: ${ZENOH_VERSION:-1.10.2}
    image: octscan-service
    init: true
    depends_on:
      - router
    volumes:
      # Connects to tcp/router:7447 (the repository's copy connects to 127.0.0.1).
      - ./zenoh/backend-client.json5:/app/configs/zenoh/backend-client.json5:ro
      - scans:/data/scans
    ports:
      # The host's loopback only, like `octscan serve` outside containers.
      - "127.0.0.1:8000:8000"   # REST API
      - "127.0.0.1:8081:8081"   # 3D view (service.viser_port)
    restart: unless-stopped

volumes:
  scans:   # the recordings: one folder per scan (service.recordings_dir=/data/scans)
