"""``python -m dmech``: the flagship demo (the same as ``python -m dmech.solvers.demo``)."""
from dmech.solvers.demo import main

if __name__ == "__main__":
    raise SystemExit(main())
