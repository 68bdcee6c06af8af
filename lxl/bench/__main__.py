"""``python -m lxl.bench``: the ``lxl-bench`` command."""

from lxl.bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
