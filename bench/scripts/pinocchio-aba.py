#!/usr/bin/env python3
"""The algorithmic floor of the arm's plant tick (issue #29): Pinocchio's forward dynamics on the
same URDF and joints, timed per call, to set beside `sim/benches/joints.rs`'s
`N7/forward_dynamics` (ours: RNEA + CRBA + Cholesky) taken in the same window.

Run with the Pinocchio the tests install (target/py-pin, tests/requirements-pin.txt):

    target/py-pin/bin/python bench/scripts/pinocchio-aba.py config/urdf/panda.urdf \
        panda_joint1 panda_joint2 panda_joint3 panda_joint4 panda_joint5 panda_joint6 panda_joint7

Every joint not named is locked at 0 (as arm/tests/pinocchio_reference.py does). Prints per call,
in microseconds, the best of 5 repeats of 20000 calls (each repeat cycles through 100 seeded random
states): `aba` (Featherstone's articulated-body algorithm, O(n)), `crba+nle+solve` (the same
algorithms as ours: the mass matrix, the bias torques, a Cholesky solve) and `overhead` (the
Python-to-C++ call of a function that does almost nothing with the same arguments, pin.neutral),
so what the C++ itself costs is about the figure less the overhead.
"""
import sys
import time

import numpy as np
import pinocchio as pin


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    urdf, dofs = sys.argv[1], sys.argv[2:]
    full = pin.buildModelFromUrdf(urdf)
    lock = [j for j in range(1, full.njoints) if full.names[j] not in dofs]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    if model.nv != len(dofs):
        sys.exit(f"reduced model has nv {model.nv}, asked for {len(dofs)} joints")
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    data = model.createData()
    rng = np.random.default_rng(29)
    states = [(pin.randomConfiguration(model), rng.uniform(-1, 1, model.nv), rng.uniform(-5, 5, model.nv))
              for _ in range(100)]

    def aba():
        for q, v, tau in states:
            pin.aba(model, data, q, v, tau)

    def crba_nle():
        for q, v, tau in states:
            m = pin.crba(model, data, q)
            m = np.triu(m) + np.triu(m, 1).T
            b = pin.nonLinearEffects(model, data, q, v)
            np.linalg.solve(m, tau - b)

    def overhead():
        for _ in states:
            pin.neutral(model)

    reps = 200  # x 100 states = 20000 calls
    print(f"pinocchio {pin.__version__}, nv = {model.nv}, per call (best of 5 x {reps * len(states)} calls):")
    for name, f in [("aba", aba), ("crba+nle+solve", crba_nle), ("overhead", overhead)]:
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(reps):
                f()
            best = min(best, (time.perf_counter() - t0) / (reps * len(states)))
        print(f"  {name:16s} {best * 1e6:8.3f} us")


if __name__ == "__main__":
    main()
