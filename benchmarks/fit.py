"""`python -m benchmarks.fit`: alias of benchmarks.fit_benchmark."""

from benchmarks.fit_benchmark import main

if __name__ == "__main__":
    raise SystemExit(main())
