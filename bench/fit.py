"""`python -m bench.fit`: alias of bench.fit_benchmark."""

from bench.fit_benchmark import main

if __name__ == "__main__":
    raise SystemExit(main())
