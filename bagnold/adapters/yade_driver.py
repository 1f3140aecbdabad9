"""YADE side of the bagnold YADE adapter: ``yade -n -x yade_driver.py SPEC.json``.

Runs inside YADE's own Python (it must not import bagnold). Reads the run specification
written by ``bagnold/adapters/yade.py`` (particles in scene coordinates, the mapped contact
parameters, cadences), builds the periodic YADE scene, runs it and writes, into the spec's
output folder::

    series_<step>.npz   ids, positions, velocities, angular_velocities  (every series step)
    sample_<step>.npz   the same plus contact_id1, contact_id2, contact_force (force on id1)

Progress lines ``bagnold-progress <step>``; errors ``bagnold-driver-error: ...`` and exit
status 3, preceded, when a check stopped the run, by ``bagnold-driver-failure <JSON>``: the
fields of the adapter's RunFailure (kind, quantity, value, limit, step; non-finite numbers as
"nan", "inf", "-inf"), so that the adapter reads numbers, not the message; at the end
``bagnold-stepping-seconds <s>`` and ``bagnold-yade-version <v>``.

Sampling happens before NewtonIntegrator in the engine loop, so positions x_k and contact
forces F(x_k) belong to the same step k; YADE's leapfrog velocities are half a step behind
(v_{k-1/2}) and are brought to step k with v_k = v_{k-1/2} + dt/2 (F_k/m + g). The run
starts from v_{-1/2} = v_0 - dt/2 a_0, so that the Scene's v_0 is the velocity at step 0 and
positions follow the velocity-Verlet trajectory of the other engines.
"""

import json
import os
import sys
import time
import traceback

import numpy as np

# the names YADE puts into a -x script's namespace, made explicit (fails loudly outside YADE)
from yade import (
    Bo1_Sphere_Aabb,
    ForceResetter,
    FrictMat,
    Ig2_Sphere_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_FrictMat_FrictMat_MindlinPhys,
    Ip2_ViscElMat_ViscElMat_ViscElPhys,
    Law2_ScGeom_MindlinPhys_Mindlin,
    Law2_ScGeom_ViscElPhys_Basic,
    MatchMaker,
    NewtonIntegrator,
    O,
    PyRunner,
    Vector3,
    ViscElMat,
    utils,
)

ERROR = {"message": None, "failure": None}
FAILURE_PREFIX = "bagnold-driver-failure "


class CheckFailed(RuntimeError):
    """A check of the recorder stopped the run (a non-finite state, a particle outside the
    cell): the fields the adapter records (bagnold.rundir's RunFailure; ``kind`` one of its
    FailureKind values) and the message."""

    def __init__(self, kind, quantity, value, limit, step, message):
        super().__init__(message)
        self.record = {"kind": kind, "quantity": quantity, "value": _json_number(value),
                       "limit": _json_number(limit), "step": int(step)}


def _json_number(value):
    value = float(value)
    if value != value:
        return "nan"
    if value in (float("inf"), float("-inf")):
        return "inf" if value > 0 else "-inf"
    return value


def fail(message):
    if ERROR["failure"] is not None:
        print(FAILURE_PREFIX + json.dumps(ERROR["failure"]), flush=True)
    print("bagnold-driver-error: " + message, flush=True)
    sys.stdout.flush()
    os._exit(3)


def build(spec):
    p = spec["particles"]
    O.periodic = True
    O.cell.setBox(spec["lx"], spec["ly_cell"], spec["lz_cell"])
    law = spec["law"]
    if law == "ViscElMat":
        c = spec["contact"]
        mobile_mat = O.materials.append(ViscElMat(
            kn=c["kn"], ks=c["ks"], cn=c["cn"], cs=c["cs"], frictionAngle=c["frictionAngle"],
            density=1.0, label="mobile"))
        fixed_mat = O.materials.append(ViscElMat(
            kn=c["kn"], ks=c["ks"], cn=c["cn"], cs=c["cs"], frictionAngle=c["frictionAngle"],
            density=1.0, label="fixed"))
        physics = Ip2_ViscElMat_ViscElMat_ViscElPhys()
        contact_law = Law2_ScGeom_ViscElPhys_Basic()
    elif law == "Mindlin":
        c = spec["contact"]
        mobile_mat = O.materials.append(FrictMat(
            young=c["young"], poisson=c["poisson"], frictionAngle=c["frictionAngle"],
            density=1.0, label="mobile"))
        fixed_mat = O.materials.append(FrictMat(
            young=c["young"], poisson=c["poisson"], frictionAngle=c["frictionAngle"],
            density=1.0, label="fixed"))

        def per_pair(mobile_value, fixed_value):
            # YADE uses the mobile mass as mbar against a fixed body: its own beta there
            return MatchMaker(matches=((mobile_mat, mobile_mat, mobile_value),
                                       (mobile_mat, fixed_mat, fixed_value),
                                       (fixed_mat, fixed_mat, mobile_value)),
                              algo="val", val=mobile_value)

        physics = Ip2_FrictMat_FrictMat_MindlinPhys(
            betan=per_pair(c["betan_mobile"], c["betan_fixed"]),
            betas=per_pair(c["betas_mobile"], c["betas_fixed"]))
        contact_law = Law2_ScGeom_MindlinPhys_Mindlin(includeAdhesion=False, calcEnergy=False,
                                                      neverErase=False)
    else:
        fail("unknown law " + repr(law))
    blocked = spec["blocked_dofs"]
    for k in range(len(p["ids"])):
        fixed = bool(p["fixed"][k])
        body = utils.sphere(tuple(p["positions"][k]), p["radii"][k],
                            material=fixed_mat if fixed else mobile_mat, fixed=fixed)
        body.state.mass = p["masses"][k]
        inertia = p["inertia"][k]
        body.state.inertia = Vector3(inertia, inertia, inertia)
        if not fixed:
            body.state.vel = Vector3(*p["velocities"][k])
            body.state.angVel = Vector3(*p["angular_velocities"][k])
            if blocked:
                body.state.blockedDOFs = blocked
        O.bodies.append(body)
    gravity = tuple(spec["gravity"])
    newton = NewtonIntegrator(damping=0.0, gravity=gravity, label="newton")
    recorder = PyRunner(command="bagnold_record()", iterPeriod=spec["runner_period"], initRun=True,
                        label="recorder")
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb()], verletDist=spec["verlet_dist"]),
        # avoidGranularRatcheting off: the relative velocity at the contact point (Eq 3),
        # lever arms |r12|/2, as the paper; ViscEl computes its own, the same way
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=False)], [physics],
                        [contact_law]),
        recorder,  # before the integrator: x_k and F(x_k) of the same step k
        newton,
    ]
    O.dt = spec["dt"]
    return newton, recorder


class Recorder:
    def __init__(self, spec):
        self.spec = spec
        self.out = spec["output_dir"]
        p = spec["particles"]
        self.ids = np.asarray(p["ids"], dtype=np.int64)
        self.masses = np.asarray(p["masses"], dtype=float)
        self.inertia = np.asarray(p["inertia"], dtype=float)
        self.fixed = np.asarray(p["fixed"], dtype=bool)
        self.gravity = np.asarray(spec["gravity"], dtype=float)
        self.dt = spec["dt"]
        self.y_offset = spec["y_offset"]
        self.z_offset = spec["z_offset"]
        self.z_limit = spec["z_limit"]
        self.planar = bool(spec["blocked_dofs"])
        self.step = 0

    def state(self):
        n = len(O.bodies)
        pos = np.empty((n, 3))
        vel = np.empty((n, 3))
        spin = np.empty((n, 3))
        force = np.empty((n, 3))
        torque = np.empty((n, 3))
        for body in O.bodies:
            k = body.id
            pos[k] = tuple(body.state.pos)
            vel[k] = tuple(body.state.vel)
            spin[k] = tuple(body.state.angVel)
            force[k] = tuple(O.forces.f(k))
            torque[k] = tuple(O.forces.t(k))
        mobile = ~self.fixed
        # leapfrog v_{k-1/2} -> v_k (blocked components stay zero)
        accel = force[mobile] / self.masses[mobile, None] + self.gravity
        ang_accel = torque[mobile] / self.inertia[mobile, None]
        if self.planar:
            accel[:, 1] = 0.0
            ang_accel[:, 0] = ang_accel[:, 2] = 0.0
        vel[mobile] += 0.5 * self.dt * accel
        spin[mobile] += 0.5 * self.dt * ang_accel
        vel[self.fixed] = 0.0
        spin[self.fixed] = 0.0
        for name, values in (("position", pos), ("velocity", vel)):
            if not np.all(np.isfinite(values)):
                bad = values[~np.isfinite(values)][0]
                raise CheckFailed("non-finite-state", name, bad, float("nan"), self.step,
                               f"non-finite state at step {self.step}")
        heights = pos[mobile, 2]
        if np.any(heights > self.z_limit) or np.any(heights < 0.0):
            # the farther end the particle crossed, and how far it went
            above = float(heights.max()) - self.z_limit
            below = -float(heights.min())
            value, limit = ((float(heights.max()), self.z_limit) if above >= below
                            else (float(heights.min()), 0.0))
            raise CheckFailed("outside-domain", "position_z", value, limit, self.step,
                           f"a particle left the periodic cell's z range "
                           f"[0, {self.z_limit:g}] at step {self.step} (the cell is "
                           "periodic in z too)")
        lx, ly = O.cell.size[0], O.cell.size[1]
        pos[:, 0] = np.mod(pos[:, 0], lx)
        pos[:, 1] = np.mod(pos[:, 1], ly)
        pos[:, 1] -= self.y_offset
        pos[:, 2] -= self.z_offset
        return pos, vel, spin

    def contacts(self):
        id1, id2, forces = [], [], []
        for inter in O.interactions:
            if not inter.isReal:
                continue
            phys = inter.phys
            id1.append(inter.id1)
            id2.append(inter.id2)
            # both laws apply -(normalForce + shearForce) to id1
            total = phys.normalForce + phys.shearForce
            forces.append((-total[0], -total[1], -total[2]))
        return (np.asarray(id1, dtype=np.int64), np.asarray(id2, dtype=np.int64),
                np.asarray(forces, dtype=float).reshape(-1, 3))

    def record(self, step):
        self.step = step
        spec = self.spec
        series = step % spec["series_every"] == 0 or step == spec["total_steps"]
        sample = step > 0 and step % spec["sample_every"] == 0
        if step % spec["progress_every"] == 0:
            print(f"bagnold-progress {step}", flush=True)
        if not (series or sample):
            return
        pos, vel, spin = self.state()
        fields = {"step": step, "ids": self.ids, "positions": pos, "velocities": vel,
                  "angular_velocities": spin}
        if series:
            np.savez(os.path.join(self.out, f"series_{step:010d}.npz"), **fields)
        if sample:
            c1, c2, cf = self.contacts()
            np.savez(os.path.join(self.out, f"sample_{step:010d}.npz"),
                     contact_id1=self.ids[c1], contact_id2=self.ids[c2], contact_force=cf,
                     **fields)


RECORDER = {"instance": None, "first_iteration": 0}


def bagnold_record():
    try:
        RECORDER["instance"].record(O.iter - RECORDER["first_iteration"])
    except Exception as exc:  # stop the loop; the main script reports it
        ERROR["message"] = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
        ERROR["failure"] = exc.record if isinstance(exc, CheckFailed) else None
        O.pause()


def start_on_step(newton, recorder, spec):
    """Make YADE's leapfrog start from the Scene's velocities v_0 at step 0.

    YADE holds v_{k-1/2}: one force evaluation at x_0 (integrator off) gives a_0, and
    v_{-1/2} = v_0 - dt/2 a_0. The shear history that evaluation started is zeroed, so
    contacts present at step 0 begin with u_t = 0 as in every engine.
    """
    newton.dead = True
    recorder.dead = True
    O.run(1, True)
    dt = spec["dt"]
    gravity = Vector3(*spec["gravity"])
    planar = bool(spec["blocked_dofs"])
    for body in O.bodies:
        if not body.dynamic:
            continue
        accel = O.forces.f(body.id) / body.state.mass + gravity
        ang_accel = O.forces.t(body.id) / body.state.inertia[0]
        if planar:
            accel[1] = 0.0
            ang_accel[0] = ang_accel[2] = 0.0
        body.state.vel = body.state.vel - 0.5 * dt * accel
        body.state.angVel = body.state.angVel - 0.5 * dt * ang_accel
    for inter in O.interactions:
        if not inter.isReal:
            continue
        for name in ("shearForce", "shearElastic", "usElastic", "usTotal"):
            if hasattr(inter.phys, name):
                setattr(inter.phys, name, Vector3(0, 0, 0))
    newton.dead = False
    recorder.dead = False
    return O.iter  # the iteration that is step 0


def refuse_constant(name):
    fail(f"the specification holds {name}: every number must be finite")


def read_spec(path):
    """The run specification: data only (strict JSON, no NaN or Infinity); nothing in it is
    ever executed or formatted into Python source."""
    with open(path, encoding="ascii") as handle:
        spec = json.load(handle, parse_constant=refuse_constant)
    if not isinstance(spec, dict):
        fail("the specification is not a JSON object")
    return spec


def main():
    spec = read_spec(sys.argv[1])
    import yade

    version = getattr(getattr(yade, "config", None), "version", "?")
    print(f"bagnold-yade-version {version}", flush=True)
    newton, recorder = build(spec)
    RECORDER["instance"] = Recorder(spec)
    # PyRunner commands run in YADE's __main__ namespace
    import __main__

    __main__.bagnold_record = bagnold_record
    total = spec["total_steps"]
    RECORDER["first_iteration"] = start_on_step(newton, recorder, spec)
    t0 = time.time()
    if total > 0:
        O.run(total, True)
    stepping = time.time() - t0
    if ERROR["message"] is not None:
        fail(ERROR["message"])
    if O.iter - RECORDER["first_iteration"] != total:
        fail(f"YADE stopped at step {O.iter - RECORDER['first_iteration']} of {total}")
    # one more force evaluation at x_total without moving: the final frame
    newton.dead = True
    recorder.dead = True
    O.run(1, True)
    try:
        RECORDER["instance"].record(total)
    except Exception as exc:
        ERROR["failure"] = exc.record if isinstance(exc, CheckFailed) else None
        fail(f"{type(exc).__name__}: {exc}")
    print(f"bagnold-stepping-seconds {stepping:.6f}", flush=True)


try:
    main()
except SystemExit:
    raise
except BaseException as exc:  # report anything to the adapter
    fail(f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
sys.stdout.flush()
os._exit(0)  # skip YADE's own shutdown, which can outlive a finished run
