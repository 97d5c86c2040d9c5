# The whole system on one host, joined through a zenoh router as it would be in the field:
# the simulator's vessels speak MAVLink over zenoh (the BlueOS mavlink-server convention,
# {ns}/vessels/{id}/mavlink_raw/in|out), the planner commands them and reads the estimates.
#
#   docker compose up --build
#   docker compose run --rm planner mission-planner status --connect tcp/zenohd:7447
#
# The router's image version matches the eclipse-zenoh Python package (pyproject.toml).
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"
    restart: unless-stopped

  sim:
    build: .
    command:
      ["mission-sim", "run", "/config/scenario.toml", "--speed", "1",
       "--connect", "tcp/zenohd:7447"]
    volumes:
      - ./configs/docker/scenario.toml:/config/scenario.toml:ro
    depends_on:
      - zenohd
    restart: unless-stopped

  planner:
    build: .
    command:
      ["mission-planner", "serve", "--config", "/config/planner.toml",
       "--connect", "tcp/zenohd:7447"]
    volumes:
      - ./configs/docker/planner.toml:/config/planner.toml:ro
      - planner-log:/var/lib/auvloc
    depends_on:
      - zenohd
      - sim
    restart: unless-stopped  # exit 1 when a thread of it died: started again

volumes:
  planner-log:
