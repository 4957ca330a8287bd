"""``python -m experiments.benchmark``: the benchmark's command line (the cold and summary parts run their
measurements so, each in a fresh process)."""

from experiments.benchmark.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
