"""`python -m mission_planner`: the same as the `mission-planner` console script."""

from mission_planner.cli import main

main()
