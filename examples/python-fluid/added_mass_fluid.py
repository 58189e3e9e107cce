#!/usr/bin/env python3
"""An external fluid participant: hydrostatic pressure plus potential-flow added mass.

Physics only: the protocol is the `fsi_participant` library in `python/`. It replaces
`fluid-solver` for the scene class of the paper's benchmark — one water block resting on one
horizontal plate that is the whole tank bottom between rigid side walls:

    scripts/run --fluid-cmd "$(scripts/python-env) examples/python-fluid/added_mass_fluid.py"

Model (README.md beside this file): the pressure on the plate's wet face is
p(x) = ρ g H + p_a(x), with p_a the linear potential-flow response of the column to the plate's
normal acceleration: for the plate motion's cosine modes cos(k_n x), k_n = nπ/L (no flow
through the side walls), p_a = Σ ρ tanh(k_n H)/k_n · ẅ_n cos(k_n x), with ρH for n = 0 (the
whole column lifted); the free surface is held at p = 0 (no gravity waves: their periods,
above 1 s, are far longer than the plate's). The acceleration is the backward difference of
the column velocities imposed by the coupler, (u^{n+1} − u^n)/Δt.

Outputs in the output directory: fluid.csv (`time,plate_force,mean_pressure`, one row per
accepted step) and fluid-summary.json.
"""

import sys

import numpy as np

from fsi_participant import ProbeWriter, Refused, Role, run, write_json


class AddedMassFluid:
    def __init__(self, scene, _args):
        info, fluid, structure = scene["scene"], scene["fluid"], scene["structure"]
        if int(info["dimension"]) != 2:
            raise ValueError("scene.dimension: the added-mass fluid is 2D only")
        if len(fluid["blocks"]) != 1 or len(structure["beams"]) != 1:
            raise ValueError("fluid.blocks, structure.beams: the added-mass fluid models one "
                             "water block on one plate")
        (x0, y0), (x1, y1) = fluid["blocks"][0]["min"], fluid["blocks"][0]["max"]
        beam = structure["beams"][0]
        (bx0, by0), (bx1, by1) = sorted([beam["start"], beam["end"]])
        self.d = d = float(info["spacing"])
        top = by0 + 0.5 * float(beam["height"])
        if by0 != by1 or abs(bx0 - x0) > 1e-9 or abs(bx1 - x1) > 1e-9 or abs(top - y0) > 1e-9:
            raise ValueError(
                f"structure.beams.0: the plate must be horizontal, span the water block's "
                f"width [{x0}, {x1}] m and carry it on its top face at y = {y0} m (its "
                f"axis runs from {beam['start']} to {beam['end']}, top face y = {top} m)")
        self.x0, self.L, self.H = x0, x1 - x0, y1 - y0
        self.columns = round(self.L / d)
        rho, g = float(fluid["density"]), -float(info["gravity"][1])
        self.hydrostatic = rho * g * self.H  # Pa on the wet face
        # Added mass per unit area in the cosine basis Φ[c, n] = cos(nπ (c + ½) / C), which is
        # orthogonal on the column centres: A = Φ diag(m_n w_n / C) Φᵀ, w_0 = 1, w_n = 2.
        n = np.arange(self.columns)
        k = n * np.pi / self.L
        m = np.where(n == 0, rho * self.H,
                     rho * np.tanh(k * self.H) / np.where(n == 0, 1.0, k))
        phi = np.cos(np.outer(n + 0.5, n) * np.pi / self.columns)
        self.added_mass = phi @ np.diag(m * np.where(n == 0, 1.0, 2.0) / self.columns) @ phi.T
        self.modal_mass = m
        self.out, self.scene_name = _args.out, info.get("name", "")

    def initialize(self, declaration):
        """Groups the declared particles into the plate's columns (x = x0 + (c + ½) d)."""
        x = declaration.positions[:, 0]
        c = np.rint((x - self.x0) / self.d - 0.5)
        off = np.abs(x - (self.x0 + (c + 0.5) * self.d))
        if declaration.dimension != 2:
            raise Refused(f"declared dimension {declaration.dimension}, the model is 2D")
        if np.any(c < 0) or np.any(c >= self.columns) or np.any(off > 1e-6 * self.d):
            bad = int(np.flatnonzero((c < 0) | (c >= self.columns) | (off > 1e-6 * self.d))[0])
            raise Refused(f"fictitious particle {bad} at x = {x[bad]:.6g} m is not at a column "
                          f"centre x0 + (c + ½) d of the plate [{self.x0}, "
                          f"{self.x0 + self.L}] m")
        self.column = c.astype(int)
        self.layers = np.bincount(self.column, minlength=self.columns)
        if np.any(self.layers == 0):
            raise Refused(f"plate column {int(np.argmin(self.layers))} holds no particle")
        self.accepted = np.zeros(self.columns)  # column velocities u^n
        self.writer = ProbeWriter(self.out / "fluid.csv", ["plate_force", "mean_pressure"])
        self.steps = 0

    def column_velocity(self, velocities):
        return np.bincount(self.column, velocities[:, 1], self.columns) / self.layers

    def pressure(self, info, velocities):
        acceleration = (self.column_velocity(velocities) - self.accepted) / info.dt
        return self.hydrostatic + self.added_mass @ acceleration

    def iterate(self, info, velocities):
        """The wet face's pressure times d (N/m), spread evenly over each column's layers."""
        forces = np.zeros_like(velocities)
        forces[:, 1] = -(self.pressure(info, velocities) * self.d / self.layers)[self.column]
        return forces

    def accept(self, info, velocities, _positions, _volumes):
        p = self.pressure(info, velocities)
        self.writer.row(info.time, [-float(p.sum()) * self.d, float(p.mean())])
        self.accepted = self.column_velocity(velocities)
        self.steps = info.step

    def finish(self):
        self.writer.close()
        write_json(self.out / "fluid-summary.json", {
            "scene": self.scene_name, "model": "hydrostatic + potential-flow added mass",
            "steps": self.steps, "columns": self.columns, "depth": self.H,
            "hydrostatic_pressure": self.hydrostatic,
            "added_mass_uniform": float(self.modal_mass[0]),
            "added_mass_first_mode": float(self.modal_mass[1]) if self.columns > 1 else None})


if __name__ == "__main__":
    sys.exit(run(Role.FLUID, AddedMassFluid, name="python-fluid",
                 description=__doc__.split("\n\n")[0]))
