"""The one benchmark command: ``python benchmarks/run.py [--quick] [--json FILE]``
(the same as ``datagen bench``; see ``datagen/bench/bench.py``)."""

from gpnet_datagen.datagen.bench.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
