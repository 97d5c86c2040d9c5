# docker-compose.yml with zenoh's security on (configs/secure/): the router takes TLS only, every
# session authenticates with its own user and password, access control lets each identity reach
# only its keys, and the vessels' MAVLink is signed. Make the secrets first:
#
#   configs/secure/make-secrets.sh
#   docker compose -f docker-compose.secure.yml up --build
#   docker compose -f docker-compose.secure.yml run --rm \
#       -v ./configs/secure/secrets/operator.json5:/config/secure/secrets/operator.json5:ro \
#       planner mission-planner status \
#       --zenoh-config /config/secure/secrets/operator.json5 --connect tls/zenohd:7447
#
# Each service mounts only its own files (never ca-key.pem, never another identity's password), at
# the paths its configs name them relative to. The images run as uid 1000 (the Dockerfile's
# auvloc user): make-secrets.sh writes its files for its own user only (0600), so run it as
# uid 1000 or hand the files to it. Only the router's TLS port is published; nothing listens in
# plain TCP. A service that exits (a client that found no router yet, a thread that died) is
# started again.
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    # router.json5 names its files relative to its directory, as zenohd reads them from its
    # working directory.
    working_dir: /config/secure
    command: ["-c", "/config/secure/router.json5"]
    volumes:
      - ./configs/secure/router.json5:/config/secure/router.json5:ro
      - ./configs/secure/secrets/router.pem:/config/secure/secrets/router.pem:ro
      - ./configs/secure/secrets/router-key.pem:/config/secure/secrets/router-key.pem:ro
      - ./configs/secure/secrets/users.txt:/config/secure/secrets/users.txt:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  sim:
    build: .
    command:
      ["mission-sim", "run", "/config/secure/scenario.toml", "--speed", "1",
       "--connect", "tls/zenohd:7447"]
    volumes:
      - ./configs/secure/scenario.toml:/config/secure/scenario.toml:ro
      - ./configs/secure/secrets/sim.json5:/config/secure/secrets/sim.json5:ro
      - ./configs/secure/secrets/ca.pem:/config/secure/secrets/ca.pem:ro
      - ./configs/secure/secrets/asv1.key:/config/secure/secrets/asv1.key:ro
      - ./configs/secure/secrets/asv2.key:/config/secure/secrets/asv2.key:ro
      - ./configs/secure/secrets/asv3.key:/config/secure/secrets/asv3.key:ro
    depends_on:
      - zenohd
    restart: unless-stopped

  planner:
    build: .
    command:
      ["mission-planner", "serve", "--config", "/config/secure/planner.toml",
       "--connect", "tls/zenohd:7447"]
    volumes:
      - ./configs/secure/planner.toml:/config/secure/planner.toml:ro
      - ./configs/secure/secrets/planner.json5:/config/secure/secrets/planner.json5:ro
      - ./configs/secure/secrets/ca.pem:/config/secure/secrets/ca.pem:ro
      - ./configs/secure/secrets/asv1.key:/config/secure/secrets/asv1.key:ro
      - ./configs/secure/secrets/asv2.key:/config/secure/secrets/asv2.key:ro
      - ./configs/secure/secrets/asv3.key:/config/secure/secrets/asv3.key:ro
      - planner-log:/var/lib/auvloc
    depends_on:
      - zenohd
      - sim
    restart: unless-stopped

volumes:
  planner-log:
