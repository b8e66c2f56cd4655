"""Plant kernel speed: one compiled RK4 substep and one 1 ms sample (target ≤ 250 ns).

Run: ``python bench/bench_plant.py``. The measurements are those of ``pneuservo bench``
(:mod:`pneuservo.bench`), run alone; quote them with the machine's load.
"""

import os

from pneuservo.bench import bench_plant_compile, bench_plant_substep


def main() -> None:
    print(f"load average: {os.getloadavg()[0]:.2f}")
    for m in (bench_plant_substep(), *bench_plant_compile()):
        target = f"  (target {m.direction} {m.target:g}: {'met' if m.met else 'NOT met'})" if m.target else ""
        print(f"{m.name:<28} {m.value:10.4g} {m.unit:<4} {m.description}{target}")


if __name__ == "__main__":
    main()
