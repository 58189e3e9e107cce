#!/usr/bin/env python3
"""An external structure participant: a clamped Euler–Bernoulli plate strip in Python.

Physics only: the coupling protocol (PROTOCOL.md) is the `fsi_participant` library in
`python/` (installed into the project venv by scripts/python-env). It shares no code with the
Rust workspace and replaces `structure-solver` in a run:

    scripts/run --structure-cmd "$(scripts/python-env) examples/python-beam/beam_participant.py"

Model (README.md beside this file): one straight beam of the scene's [structure] section,
Euler–Bernoulli (no shear deformation, no rotary inertia, no axial motion), cubic Hermite
elements with consistent mass, Newmark (β = (1−α)²/4, γ = ½ − α; `integrator = "hht"`
evaluates the forces at t_{n+1+α}); `plate = true` uses D = E h³ / (12 (1 − ν²)). The
fictitious particles are those structure-solver declares (PROTOCOL.md §3).

Outputs in the output directory: probes.csv (`time,<probe names>`, one row per accepted
step) and structure-summary.json (static answers, as structure-solver writes them).
"""

import math
import sys

import numpy as np

from fsi_participant import FLAG_FREE_SIDE, Declaration, ProbeWriter, Role, run, write_json


def hermite(xi, le):
    """Cubic Hermite shape functions on [0, le] at ξ = x/le: values, d/dx, d²/dx²."""
    n = np.array([1 - 3 * xi**2 + 2 * xi**3, le * (xi - 2 * xi**2 + xi**3),
                  3 * xi**2 - 2 * xi**3, le * (-xi**2 + xi**3)])
    d1 = np.array([(-6 * xi + 6 * xi**2) / le, 1 - 4 * xi + 3 * xi**2,
                   (6 * xi - 6 * xi**2) / le, -2 * xi + 3 * xi**2])
    d2 = np.array([(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le,
                   (6 - 12 * xi) / le**2, (-2 + 6 * xi) / le])
    return n, d1, d2


def cells(extent, spacing, key):
    ratio = extent / spacing
    count = round(ratio)
    if count < 1 or abs(ratio - count) > 1e-9 * max(ratio, 1.0):
        raise ValueError(f"structure.beams.0.{key}: {extent} m is not a whole multiple of "
                         f"the particle spacing {spacing} m")
    return count


class EulerBernoulliBeam:
    """Transverse deflection w(s) along e₂ and rotation θ = w′ per node; supported DOFs are
    removed. Tangential particle forces enter only through their moment about the neutral
    axis, −r (f·t), the adjoint of the velocity map v = ẇ e₂ − r θ̇ t."""

    def __init__(self, scene, args):
        info, structure = scene["scene"], scene["structure"]
        if int(info.get("dimension", 2)) != 2:
            raise ValueError("the Python beam is 2D only (scene.dimension = 2)")
        if len(structure["beams"]) != 1:
            raise ValueError(f"the Python beam models one beam, the scene has "
                             f"{len(structure['beams'])}")
        beam = structure["beams"][0]
        self.out, self.scene_name = args.out, info.get("name", "")
        d = float(info["spacing"])
        start, end = np.array(beam["start"], float), np.array(beam["end"], float)
        L = float(np.linalg.norm(end - start))
        self.t = (end - start) / L
        self.e2 = np.array([-self.t[1], self.t[0]])
        h, width = float(beam["height"]), float(beam.get("width") or 1.0)
        material = structure["material"]
        E, nu = float(material["young"]), float(material["poisson"])
        self.EI = E * width * h**3 / 12.0 / ((1.0 - nu**2) if structure.get("plate") else 1.0)
        mass = float(material["density"]) * width * h  # per unit length

        ne = self.elements = int(getattr(args, "elements", None) or beam["elements"])
        le = self.le = L / ne
        ndof = 2 * (ne + 1)
        ke = self.EI / le**3 * np.array([
            [12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
            [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
        me = mass * le / 420.0 * np.array([
            [156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
            [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
        K, M = np.zeros((ndof, ndof)), np.zeros((ndof, ndof))
        for e in range(ne):
            K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += ke
            M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += me

        # Loads of every step (self weight, distributed, nodal; transverse parts) and the
        # scene's analytic load, which enters only the static reference answer.
        q = mass * float(np.array(info.get("gravity", [0.0, 0.0]), float) @ self.e2) \
            if structure.get("self_weight", True) else 0.0
        if beam.get("distributed_load") is not None:
            q += float(np.array(beam["distributed_load"], float) @ self.e2)
        self.applied = self.uniform_load(q)
        for load in beam.get("nodal_loads", []):
            node = load["position"] * ne
            if abs(node - round(node)) > 1e-9 * ne:
                raise ValueError(f"nodal load at {load['position']}: not at a node of {ne} "
                                 "elements")
            if load.get("force") is not None:
                self.applied[2 * round(node)] += float(np.array(load["force"], float) @ self.e2)
            if load.get("moment") is not None:
                self.applied[2 * round(node) + 1] += float(load["moment"][0])
        analytic = beam.get("analytic_load")
        self.analytic = self.uniform_load(
            0.0 if analytic is None else float(np.array(analytic, float) @ self.e2))

        fixed = set()
        for node, support in ((0, beam.get("start_support", "free")),
                              (ne, beam.get("end_support", "free"))):
            if support in ("clamped", "pinned"):
                fixed.add(2 * node)
            if support == "clamped":
                fixed.add(2 * node + 1)
        self.free = np.array([i for i in range(ndof) if i not in fixed])
        self.K = K[np.ix_(self.free, self.free)]
        self.M = M[np.ix_(self.free, self.free)]

        # Fictitious particles: along i, across j, at s = (i + ½) d and r = −h/2 + (j + ½) d.
        along, across = cells(L, d, "end"), cells(h, d, "height")
        free_side = beam.get("free_side", "none")
        if free_side != "none" and abs(self.e2[1]) < 1e-9:
            raise ValueError("structure.beams.0.free_side: below/above needs a section "
                             "direction with a vertical (y) component")
        lowest_first = self.e2[1] > 0.0
        free_layer = {"none": None, "below": 0 if lowest_first else across - 1,
                      "above": across - 1 if lowest_first else 0}[free_side]
        i, j = np.divmod(np.arange(along * across), across)
        self.s, self.r = (i + 0.5) * d, -0.5 * h + (j + 0.5) * d
        self.flags = np.where(j == free_layer, FLAG_FREE_SIDE, 0)
        self.reference = start + np.outer(self.s, self.t) + np.outer(self.r, self.e2)
        self.volume = d * d
        # Particle rows ← free DOFs: w, θ = w′, κ = w″.
        self.W, self.T, self.C = (m[:, self.free] for m in self.interpolation(self.s))

        self.probes = []
        for probe in structure.get("probes", []):
            if int(probe.get("beam", 0)) != 0:
                raise ValueError(f"probe {probe['name']}: only beam 0 exists")
            w, th, _ = (m[0, self.free] for m in self.interpolation([probe["position"] * L]))
            row = {"displacement_x": w * self.e2[0], "displacement_y": w * self.e2[1],
                   "rotation_z": th}.get(probe["component"])
            if row is None:
                raise ValueError(f"probe {probe['name']}: component {probe['component']} is "
                                 "not available in 2D")
            self.probes.append((probe["name"], row))

        self.alpha = float(structure.get("alpha", 0.0))
        self.hht = structure.get("integrator", "newmark") == "hht"
        self.beta, self.gamma = (1.0 - self.alpha) ** 2 / 4.0, 0.5 - self.alpha
        self.dt = None
        # At rest and undeformed; a⁰ from the applied loads (as structure-solver).
        self.u, self.v = np.zeros(len(self.free)), np.zeros(len(self.free))
        self.load = self.applied[self.free].copy()
        self.a = np.linalg.solve(self.M, self.load)
        self.step, self.time, self.trial, self.solves = 0, 0.0, None, 0
        self.writer = None

    def uniform_load(self, q):
        f = np.zeros(2 * (self.elements + 1))
        le = self.le
        for e in range(self.elements):
            f[2 * e:2 * e + 4] += q * np.array([le / 2, le**2 / 12, le / 2, -le**2 / 12])
        return f

    def interpolation(self, s):
        rows = [np.zeros((len(s), 2 * (self.elements + 1))) for _ in range(3)]
        for p, sp in enumerate(s):
            e = min(int(math.floor(sp / self.le)), self.elements - 1)
            for k, values in enumerate(hermite((sp - e * self.le) / self.le, self.le)):
                rows[k][p, 2 * e:2 * e + 4] = values
        return rows

    # -- the participant's operations (fsi_participant calls these) -------------------------
    def declare(self):
        self.writer = ProbeWriter(self.out / "probes.csv", [n for n, _ in self.probes])
        return Declaration(self.reference, np.full(len(self.s), self.volume), self.flags)

    def iterate(self, info, forces):
        """One step from the accepted state under the particle forces; returns ũ (N, 2)."""
        if info.step != self.step + 1:
            raise ValueError(f"asked for step {info.step}, the accepted state is {self.step}")
        dt, b, g = info.dt, self.beta, self.gamma
        if self.dt != dt:
            stiffness = (1.0 + self.alpha) * self.K if self.hht else self.K
            self.inverse = np.linalg.inv(stiffness + self.M / (b * dt * dt))
            self.dt = dt
        load = self.applied[self.free] + self.W.T @ (forces @ self.e2) \
            + self.T.T @ (-self.r * (forces @ self.t))
        u, v, a = self.u, self.v, self.a
        rhs = load + self.M @ (u / (b * dt * dt) + v / (b * dt) + (0.5 / b - 1.0) * a)
        if self.hht:
            rhs += self.alpha * (load - self.load + self.K @ u)
        u1 = self.inverse @ rhs
        a1 = (u1 - u) / (b * dt * dt) - v / (b * dt) - (0.5 / b - 1.0) * a
        v1 = v + dt * ((1.0 - g) * a + g * a1)
        self.trial = (info.step, info.time, u1, v1, a1, load)
        self.solves += 1
        return np.outer(self.W @ v1, self.e2) - np.outer(self.r * (self.T @ v1), self.t)

    def accept(self, info, _velocities):
        """Commits the trial of the step; returns positions (N, 2) and volumes (N)."""
        if self.trial is None or self.trial[0] != info.step:
            raise ValueError(f"accept of step {info.step} without a structure solve of it")
        self.step, self.time, self.u, self.v, self.a, self.load = self.trial
        self.trial = None
        w, th, kappa = self.W @ self.u, self.T @ self.u, self.C @ self.u
        positions = self.reference + np.outer(w, self.e2) + self.r[:, None] * (
            np.outer(np.cos(th) - 1.0, self.e2) - np.outer(np.sin(th), self.t))
        self.writer.row(self.time, [v for _, v in self.probe_values()])
        return positions, self.volume * (np.cos(th) + th * np.sin(th) - self.r * kappa)

    def finish(self):
        self.writer.close()
        summary = {
            "scene": self.scene_name, "model": "euler-bernoulli (cubic Hermite, Python)",
            "dimension": 2, "elements": self.elements,
            "degrees_of_freedom": int(len(self.free)), "fictitious_particles": len(self.s),
            "steps": self.step, "time": self.time, "structure_solves": self.solves,
            "bending_stiffness": self.EI}
        for prefix, values in (("static_", self.probe_values(self.static(True))),
                               ("static_applied_", self.probe_values(self.static(False))),
                               ("final_", self.probe_values())):
            summary.update({prefix + name: value for name, value in values})
        write_json(self.out / "structure-summary.json", summary)

    def probe_values(self, u=None):
        return [(name, float(row @ (self.u if u is None else u))) for name, row in self.probes]

    def static(self, analytic=True):
        load = self.applied + (self.analytic if analytic else 0.0)
        return np.linalg.solve(self.K, load[self.free])


def options(parser):
    parser.add_argument("--elements", type=int, help="Hermite elements (default: the scene's)")
    parser.add_argument("--static", action="store_true",
                        help="print the static answer (applied + analytic load) as JSON, exit")


def static_only(beam, args):
    if args.static:
        import json
        print(json.dumps({"static": dict(beam.probe_values(beam.static(True)))}, indent=2))
        return 0
    return None


if __name__ == "__main__":
    sys.exit(run(Role.STRUCTURE, EulerBernoulliBeam, name="python-beam",
                 description=__doc__.split("\n\n")[0], add_arguments=options,
                 offline=static_only))
