"""``python -m recede ...``: the ``recede`` command line (what a sweep launches for each run)."""

from recede.cli import main

if __name__ == "__main__":
    main()
