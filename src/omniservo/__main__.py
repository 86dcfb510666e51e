"""``python -m omniservo``: the command line (:mod:`omniservo.cli`)."""

from omniservo.cli import main

if __name__ == "__main__":
    main()
