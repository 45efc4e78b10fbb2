#!/usr/bin/env python3
"""Reference values from Pinocchio for arm/tests/pinocchio.rs (not our code: the independent check).

Reads one JSON request on stdin:
  {"urdf": path, "dofs": [joint names, chain order], "gravity": [gx, gy, gz],
   "states": [{"q": [...], "v": [...], "a": [...], "tau": [...]}, ...], "tip": link name}
Every joint of the URDF not in "dofs" is locked at its neutral position (0) with
pinocchio.buildReducedModel. Prints one JSON object on stdout:
  {"version": pinocchio version, "limits": [[lower, upper], ...],
   "results": [{"M": [[...]], "g": [...], "rnea": [...], "nle": [...], "aba": [...],
                "kinetic": float, "potential": float,
                "tip_pos": [x, y, z], "tip_rot": [[...]], "tip_jac": [[...] x 6]}, ...]}
(the tip link's frame by framesForwardKinematics, its Jacobian by computeFrameJacobian in
LOCAL_WORLD_ALIGNED: rows linear then angular velocity, columns in the order of "dofs").
Vectors are in the order of "dofs".
With the single argument --erd-panda it prints the path of example-robot-data's panda.urdf instead.
"""
import glob
import json
import os
import sys

import numpy as np
import pinocchio as pin


def erd_panda():
    hits = glob.glob(
        os.path.join(sys.prefix, "lib", "python*", "site-packages", "cmeel.prefix", "share",
                     "example-robot-data", "robots", "panda_description", "urdf", "panda.urdf"))
    if not hits:
        sys.exit("example-robot-data's panda.urdf not found under " + sys.prefix)
    print(hits[0])


def main():
    if sys.argv[1:] == ["--erd-panda"]:
        erd_panda()
        return
    req = json.load(sys.stdin)
    full = pin.buildModelFromUrdf(req["urdf"])
    dofs = req["dofs"]
    lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in dofs]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    names = list(model.names)
    missing = [n for n in dofs if n not in names]
    if missing or model.nv != len(dofs):
        sys.exit(f"reduced model has joints {names[1:]} (nv {model.nv}), asked for {dofs}")
    model.gravity.linear = np.array(req["gravity"], dtype=float)
    data = model.createData()
    jids = [names.index(n) for n in dofs]
    iv = [model.joints[j].idx_v for j in jids]

    def to_q(x):
        q = pin.neutral(model)
        for j, xi in zip(jids, x):
            jm = model.joints[j]
            if jm.nq == 2:  # continuous joint: (cos, sin)
                q[jm.idx_q], q[jm.idx_q + 1] = np.cos(xi), np.sin(xi)
            else:
                q[jm.idx_q] = xi
        return q

    def to_v(x):
        v = np.zeros(model.nv)
        v[iv] = x
        return v

    def out(v):
        return [float(v[i]) for i in iv]

    tip = model.getFrameId(req["tip"])
    if tip >= len(model.frames):
        sys.exit(f"no frame {req['tip']!r} in the model")
    results = []
    for s in req["states"]:
        q, v, a, tau = to_q(s["q"]), to_v(s["v"]), to_v(s["a"]), to_v(s["tau"])
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T  # crba fills the upper triangle
        results.append({
            "M": [[float(m[i, j]) for j in iv] for i in iv],
            "g": out(pin.computeGeneralizedGravity(model, data, q)),
            "rnea": out(pin.rnea(model, data, q, v, a)),
            "nle": out(pin.nonLinearEffects(model, data, q, v)),
            "aba": out(pin.aba(model, data, q, v, tau)),
            "kinetic": float(pin.computeKineticEnergy(model, data, q, v)),
            "potential": float(pin.computePotentialEnergy(model, data, q)),
        })
        pin.framesForwardKinematics(model, data, q)
        placement = data.oMf[tip]
        jac = pin.computeFrameJacobian(model, data, q, tip, pin.LOCAL_WORLD_ALIGNED)
        results[-1].update({
            "tip_pos": [float(x) for x in placement.translation],
            "tip_rot": [[float(x) for x in row] for row in placement.rotation],
            "tip_jac": [[float(jac[r, i]) for i in iv] for r in range(6)],
        })
    limits = [[float(model.lowerPositionLimit[model.joints[j].idx_q]),
               float(model.upperPositionLimit[model.joints[j].idx_q])] for j in jids]
    json.dump({"version": pin.__version__, "limits": limits, "results": results}, sys.stdout)


if __name__ == "__main__":
    main()
