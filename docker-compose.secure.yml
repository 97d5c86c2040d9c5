# docker-compose.yml with zenoh's security on (configs/secure/): the router takes TLS only, every
# session authenticates with its own user and password, access control lets each identity reach
# only its keys, and the vessels' MAVLink is signed. Make the secrets first:
#
#   configs/secure/make-secrets.sh
#   docker compose -f docker-compose.secure.yml up --build
#   docker compose -f docker-compose.secure.yml run --rm planner mission-planner status \
#       --zenoh-config /config/secure/secrets/operator.json5 --connect tls/zenohd:7447
#
# Only the router's TLS port is published; nothing listens in plain TCP.
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    # router.json5 names its files relative to its directory, as zenohd reads them from its
    # working directory.
    working_dir: /config/secure
    command: ["-c", "/config/secure/router.json5"]
    volumes:
      - ./configs/secure:/config/secure:ro
    ports:
      - "7447:7447"

  sim:
    build: .
    command:
      ["mission-sim", "run", "/config/secure/scenario.toml", "--speed", "1",
       "--connect", "tls/zenohd:7447"]
    volumes:
      - ./configs/secure:/config/secure:ro
    depends_on:
      - zenohd

  planner:
    build: .
    command:
      ["mission-planner", "serve", "--config", "/config/secure/planner.toml",
       "--connect", "tls/zenohd:7447"]
    volumes:
      - ./configs/secure:/config/secure:ro
      - planner-log:/var/lib/auvloc
    depends_on:
      - zenohd
      - sim

volumes:
  planner-log:
