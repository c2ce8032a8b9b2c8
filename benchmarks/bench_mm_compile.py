"""First-run (compile) time of whole-body law loops, and the size of their generated source.

For each law named on the command line (``computed_torque`` or ``neural:N``, N RBF centres),
the closed loop of ``tests/manipulator/test_robust_compiled.py`` (a planar 2-link arm, the
circle carried along a line, 0.1 s) is generated and its first ``nh.simulate`` call timed:
that compiles (or loads) every kernel and the loop. In order: run it in an empty
``NONHOLO_CACHE_DIR`` and the first law pays for the shared kernels. Time is measured, never
asserted.

Usage::

    NONHOLO_CACHE_DIR=$(mktemp -d) python benchmarks/bench_mm_compile.py computed_torque neural:64
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import nonholo as nh
from nonholo.kernels import compose
from nonholo.manipulator import MobileManipulator, PlanarArm
from nonholo.manipulator import robust as R
from nonholo.manipulator.references import EECircle, WholeBodyReference


def _model() -> MobileManipulator:
    arm = PlanarArm(lengths=[0.5, 0.4], masses=[2.0, 1.2], com=[0.22, 0.17], inertias=[0.05, 0.03])
    p = nh.PlatformParams(mass=12.0, inertia=3.5, wheel_radius=0.15, half_track=0.3, com_offset=0.1)
    return MobileManipulator(nh.Platform(p), arm, mount=(0.2, 0.05, 0.3))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("laws", nargs="+", help="computed_torque | neural:N")
    args = parser.parse_args(argv)
    mm = _model()
    vg = nh.controllers.VelocityGain()
    ref = WholeBodyReference(
        EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )
    lines: list[int] = []
    load = compose._load

    def counting(source: str, label: str = "") -> object:
        lines.append(source.count("\n"))
        return load(source, label=label)

    compose._load = counting
    print("| law | controller states | generated lines | first run (s) |")
    print("|---|---:|---:|---:|")
    for spec in args.laws:
        name, _, nc = spec.partition(":")
        law = R.ComputedTorque(mm, vg) if name == "computed_torque" else R.NeuralWholeBody(
            mm, vg, n_centres=int(nc or 64)
        )
        t0 = time.perf_counter()
        res = nh.simulate(mm, law, ref, (0.0, -0.1, 0.1, -0.3, 1.5), t_final=0.1, dt=1e-2)
        wall = time.perf_counter() - t0
        assert res.info["kernel"] == "compiled", res.info.get("kernel_reason")
        nz = int(np.shape(res.z)[-1])
        print(f"| {spec} | {nz} | {lines[-1] if lines else '-'} | {wall:.1f} |")


if __name__ == "__main__":
    main()
