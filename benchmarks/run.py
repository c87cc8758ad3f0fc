"""The one benchmark command: ``python benchmarks/run.py [--quick] [--json FILE]``
(the same as ``datagen bench``; see ``datagen/bench.py``)."""

from datagen.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
