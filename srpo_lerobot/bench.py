"""srpo-bench: one entry point for the project's benchmarks, `srpo-bench NAME [--options]`.

python -m srpo_lerobot.bench progress --dataset.root=DIR --seed=0
"""

import importlib
import sys

# benchmark name -> module whose `main()` runs it (parsing the remaining command line)
BENCHMARKS: dict[str, str] = {
    "progress": "srpo_lerobot.bench_progress",
    "online": "srpo_lerobot.bench_online",
}


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHMARKS:
        print(f"usage: srpo-bench {{{','.join(BENCHMARKS)}}} [--options]", file=sys.stderr)
        sys.exit(2)
    name = sys.argv.pop(1)
    importlib.import_module(BENCHMARKS[name]).main()


if __name__ == "__main__":
    main()
