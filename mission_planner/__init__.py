"""The planner: formation engine, MAVLink mission client, planner daemon and operator CLI."""
