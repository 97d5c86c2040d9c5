"""`python -m sim`: the same as the `mission-sim` console script."""

from sim.cli import main

main()
