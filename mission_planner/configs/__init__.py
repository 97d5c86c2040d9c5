"""The built-in planner configs (package data): ``paper-multi-planner`` goes with the
``paper-multi`` scenario run by ``mission-sim run`` on loopback."""
