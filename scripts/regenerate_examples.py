"""Regenerate the committed C examples in generated/examples/ (tests check they are current)."""
from pathlib import Path

from dmech import derive
from dmech import solvers

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {"double_pendulum": lambda: derive.euler_lagrange(derive.models.double_pendulum().model, "midpoint")}


def main() -> None:
    for name, make in EXAMPLES.items():
        print("wrote", solvers.export_c(make(), ROOT / "generated" / "examples" / name))


if __name__ == "__main__":
    main()
