"""Run every benchmark: ``python -m benchmarks`` (or ``make bench``). Each writes its tables
and figures to ``benchmarks/results/``."""
import importlib
import pkgutil
import sys
import time

import benchmarks

#: Benchmarks that slice with PrusaSlicer (long, and the slicer may be absent): they run only
#: when named, ``python -m benchmarks bench_print``.
ONLY_WHEN_NAMED = {"bench_print", "bench_print_cross", "bench_toolpath_shading"}


def main() -> int:
    names = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__)
                   if m.name.startswith("bench_"))
    only = set(sys.argv[1:])
    for name in names:
        if (only and name not in only) or (not only and name in ONLY_WHEN_NAMED):
            continue
        module = importlib.import_module(f"benchmarks.{name}")
        print(f"== {name} ==", flush=True)
        start = time.perf_counter()
        module.main([])
        print(f"== {name}: {time.perf_counter() - start:.0f} s ==", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
