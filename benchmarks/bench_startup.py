"""First-run latency of scenarios/robust_circle.toml in a fresh process, split into its parts.

Runs, each in a fresh Python process and in the same run (so that only ratios matter on a
shared machine):

* the baseline: ``import numpy, scipy, matplotlib; matplotlib.use('Agg');
  import matplotlib.pyplot`` (the compiled-core issue's yardstick);
* the first run with an empty compilation cache (``NONHOLO_CACHE_DIR`` a new directory), then
  with the cache it left (warm), each as ``load_scenario(...).run()`` and instrumented: the
  time to import ``nonholo.scenario``, to load the scenario, to import numba, and each numba
  dispatcher's compile-or-load (by function name, whether it came from the disk cache), and
  the whole process's wall and CPU time.

``PYTHONDONTWRITEBYTECODE`` is dropped from the children's environment, as an installed
package has its bytecode; one warm-up process of each kind runs first and is not counted.

Usage::

    python benchmarks/bench_startup.py [--reps 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "robust_circle.toml"
BARE = "import numpy, scipy, matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot"

#: The instrumented first run: prints one JSON line with its split.
PROBE = """
import json, sys, time
t0 = time.perf_counter()
import nonholo.scenario
t1 = time.perf_counter()
sc = nonholo.scenario.load_scenario({scenario!r})
t2 = time.perf_counter()
from nonholo.kernels import jit
jit.ensure_compiled()
t3 = time.perf_counter()
from numba.core import dispatcher
compiles = []
_compile = dispatcher.Dispatcher.compile
depth = [0]
def compile(self, sig):
    depth[0] += 1
    before = len(self.overloads)
    c0 = time.perf_counter()
    try:
        return _compile(self, sig)
    finally:
        depth[0] -= 1
        hits = self._cache_hits.get(sig, 0) if hasattr(self, "_cache_hits") else 0
        compiles.append(dict(name=self.py_func.__qualname__, depth=depth[0],
                             seconds=time.perf_counter() - c0,
                             cached=sum(self._cache_hits.values()) > 0,
                             new=len(self.overloads) > before))
dispatcher.Dispatcher.compile = compile
sc.run()
t4 = time.perf_counter()
print(json.dumps(dict(import_scenario=t1 - t0, load=t2 - t1, import_numba=t3 - t2,
                      run=t4 - t3, compiles=compiles, modules=len(sys.modules),
                      scipy_linalg="scipy.linalg" in sys.modules,
                      matplotlib="matplotlib" in sys.modules)))
"""

PLAIN = (f"from nonholo.scenario import load_scenario; "
         f"load_scenario({str(SCENARIO)!r}).run()")  # fmt: skip


def fresh(code: str, env: dict[str, str]) -> tuple[float, float, str]:
    """Run ``code`` in a fresh interpreter: (wall seconds, CPU seconds of the child, stdout)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], check=True, env=env,
                         capture_output=True, text=True)  # fmt: skip
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, out.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3, help="repetitions of each warm timing")
    ap.add_argument("--json", help="also write the figures as JSON to this file")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.pop("NUMBA_CACHE_DIR", None)
    cold_dir = Path(tempfile.mkdtemp(prefix="nonholo-cold-"))
    env["NONHOLO_CACHE_DIR"] = str(cold_dir)
    probe = PROBE.format(scenario=str(SCENARIO))
    try:
        fresh(BARE, env)  # warm-up: bytecode and the page cache
        cold = fresh(probe, env)
        bare, warm_plain = [], []
        for _ in range(args.reps):  # alternated, so that both see the same load
            bare.append(fresh(BARE, env))
            warm_plain.append(fresh(PLAIN, env))
        warm_probe = fresh(probe, env)
        cold_plain_dir = Path(tempfile.mkdtemp(prefix="nonholo-cold-"))
        env["NONHOLO_CACHE_DIR"] = str(cold_plain_dir)
        cold_plain = fresh(PLAIN, env)
        bare.append(fresh(BARE, env))  # one more beside the cold run
        shutil.rmtree(cold_plain_dir, ignore_errors=True)
    finally:
        shutil.rmtree(cold_dir, ignore_errors=True)
    t_bare = float(np.median([b[0] for b in bare]))
    c_bare = float(np.median([b[1] for b in bare]))
    t_warm = float(np.median([w[0] for w in warm_plain]))
    c_warm = float(np.median([w[1] for w in warm_plain]))
    # the median of each warm run over the bare run just before it: the load drifts less
    pair = float(np.median([w[0] / b[0] for b, w in zip(bare, warm_plain, strict=False)]))
    pair_cpu = float(np.median([w[1] / b[1] for b, w in zip(bare, warm_plain, strict=False)]))
    figures: dict[str, Any] = {
        "load_average": os.getloadavg(),
        "bare": {"wall": t_bare, "cpu": c_bare},
        "cold": {"wall": cold_plain[0], "cpu": cold_plain[1],
                 "ratio_wall": cold_plain[0] / t_bare, "ratio_cpu": cold_plain[1] / c_bare},
        "warm": {"wall": t_warm, "cpu": c_warm,
                 "ratio_wall": t_warm / t_bare, "ratio_cpu": c_warm / c_bare,
                 "pair_ratio_wall": pair, "pair_ratio_cpu": pair_cpu},
        "cold_split": json.loads(cold[2]),
        "warm_split": json.loads(warm_probe[2]),
    }  # fmt: skip
    print(f"load average {figures['load_average'][0]:.2f}; wall (CPU) seconds, medians")
    print(f"bare import           {t_bare:6.2f} ({c_bare:.2f})")
    print(
        f"first run, empty cache {cold_plain[0]:6.2f} ({cold_plain[1]:.2f})"
        f"  ratio {cold_plain[0] / t_bare:.2f} (CPU {cold_plain[1] / c_bare:.2f}), target <= 10"
    )
    print(
        f"first run, warm cache  {t_warm:6.2f} ({c_warm:.2f})"
        f"  ratio {t_warm / t_bare:.2f} (CPU {c_warm / c_bare:.2f}; pairwise {pair:.2f},"
        f" CPU {pair_cpu:.2f}), target <= 1.5"
    )
    for label in ("cold_split", "warm_split"):
        s = figures[label]
        print(
            f"{label}: import nonholo.scenario {s['import_scenario']:.3f}, load {s['load']:.3f},"
            f" import numba {s['import_numba']:.3f}, run {s['run']:.3f} s;"
            f" {s['modules']} modules, scipy.linalg {s['scipy_linalg']},"
            f" matplotlib {s['matplotlib']}"
        )
        for c in s["compiles"]:  # the generated loops' functions (numba's own overloads left out)
            if "<locals>" in c["name"] or (c["seconds"] < 0.002 and not c["cached"]):
                continue
            print(
                f"    {'  ' * c['depth']}{c['name']:<40} {c['seconds']:7.3f} s"
                f" {'cache' if c['cached'] else 'compiled'}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
