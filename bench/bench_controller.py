"""Controller speed: ``AdaptiveController.step`` from Python (target ≤ 5 µs) and
``apc_step`` inside a compiled loop.

Run: ``python bench/bench_controller.py``. Same measurements as ``pneuservo bench``.
"""

import os

from pneuservo.bench import bench_controller


def main() -> None:
    print(f"load average: {os.getloadavg()[0]:.2f}")
    for m in bench_controller():
        print(f"{m.name:<28} {m.value:10.4g} {m.unit:<4} {m.description}")


if __name__ == "__main__":
    main()
