"""`python -m mission_planner` and the `mission-planner` console script (mission_planner.cli)."""

from protocol.entry import launch


def main() -> None:
    """Console-script entry point."""
    launch("mission_planner.cli")


if __name__ == "__main__":
    main()
