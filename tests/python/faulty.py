#!/usr/bin/env python3
"""Participants that break the protocol on purpose (tests only), on fsi_participant.

Structure faults (`--role structure`): it declares the scene's first beam as
structure-solver would, then
  shifted          moves every declared particle 0.3 d along the beam (off the lattice);
  missing-layer    leaves out the last layer across the section;
  nan-velocities   answers the Iterate of step 3 with a NaN (skipping the sender's check);
  short-velocities answers the Iterate of step 3 with one value too few;
  nan-geometry     answers the AcceptStep of step 3 with a NaN position.
Until the fault it answers with zero velocities and the undeformed geometry.

Fluid fault (`--role fluid`):
  count-ack        acknowledges the declaration with one particle fewer than declared.
"""

import argparse
import sys

import numpy as np

from fsi_participant import Command, Declaration, Role, run
from fsi_participant import participant as protocol
from fsi_participant import cli as runner

FAULT_STEP = 3


def plate(scene):
    beam, d = scene["structure"]["beams"][0], float(scene["scene"]["spacing"])
    start, end = np.array(beam["start"], float), np.array(beam["end"], float)
    t = (end - start) / np.linalg.norm(end - start)
    e2 = np.array([-t[1], t[0]])
    along, across = round(np.linalg.norm(end - start) / d), round(float(beam["height"]) / d)
    i, j = np.divmod(np.arange(along * across), across)
    r = -0.5 * float(beam["height"]) + (j + 0.5) * d
    return start + np.outer((i + 0.5) * d, t) + np.outer(r, e2), j, across, d, t


class FaultyStructure:
    def __init__(self, scene, args):
        positions, j, across, d, t = plate(scene)
        keep = np.ones(len(j), bool)
        if args.fault == "shifted":
            positions = positions + 0.3 * d * t
        elif args.fault == "missing-layer":
            keep = j < across - 1
        self.fault = args.fault
        self.declaration = Declaration(positions[keep], np.full(keep.sum(), d * d),
                                       np.zeros(keep.sum()))

    def declare(self):
        return self.declaration

    def iterate(self, info, forces):
        v = np.zeros(forces.size)
        if info.step == FAULT_STEP and self.fault == "nan-velocities":
            v[7] = np.nan
        if info.step == FAULT_STEP and self.fault == "short-velocities":
            v = v[:-1]
        return v

    def accept(self, info, _velocities):
        positions = self.declaration.positions.copy()
        if info.step == FAULT_STEP and self.fault == "nan-geometry":
            positions[2, 1] = np.nan
        return positions, self.declaration.volumes

    def finish(self):
        pass


def unchecked(values, expected, what, sender, info):
    """The library's buffer check, skipped for this process's own outputs."""
    if sender == Role.STRUCTURE and what in ("velocities", "geometry"):
        return np.asarray(values, dtype=np.float64).ravel()
    return checked(values, expected, what, sender, info)


checked = protocol.check_buffer


class CountAckFluid:
    """Acknowledges with count N − 1; nothing after the handshake is implemented."""

    def __init__(self, scene, args):
        pass

    def initialize(self, declaration):
        pass


def count_ack(endpoint, solver, startup_timeout=60.0):
    m = endpoint.receive(Role.STRUCTURE, lambda m: m.sender == Role.STRUCTURE
                         and m.command == Command.INITIALIZE, timeout=startup_timeout)
    reply = endpoint.header(Command.INITIALIZE, to=m.header)
    reply.count = m.header.count - 1
    endpoint.send(reply)
    endpoint.receive(Role.COUPLER, lambda m: False)  # until the coupler's Abort


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--role", choices=["structure", "fluid"], required=True)
    role = Role[pre.parse_known_args()[0].role.upper()]
    protocol.check_buffer = unchecked
    runner.drive_fluid = count_ack
    options = lambda p: (p.add_argument("--role", required=True), p.add_argument("--fault"))
    sys.exit(run(role, CountAckFluid if role == Role.FLUID else FaultyStructure,
                 name=f"faulty-{role.label}", add_arguments=options))
