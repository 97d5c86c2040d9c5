"""`python -m sim` and the `mission-sim` console script (sim.cli)."""

from protocol.entry import launch


def main() -> None:
    """Console-script entry point."""
    launch("sim.cli")


if __name__ == "__main__":
    main()
