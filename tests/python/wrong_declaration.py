#!/usr/bin/env python3
"""A structure participant whose declaration breaks PROTOCOL.md §3 on purpose (tests only).

It declares the scene's first beam as structure-solver would, then spoils it:
`--mode shifted` moves every particle 0.3 d along the beam (off the fluid's lattice),
`--mode missing-layer` leaves out the layer across the section farthest from the start
face. The fluid must refuse it at the handshake; nothing after the handshake is implemented.
"""

import sys

import numpy as np

from fsi_participant import Declaration, Role, run


class WrongDeclaration:
    def __init__(self, scene, args):
        beam, d = scene["structure"]["beams"][0], float(scene["scene"]["spacing"])
        start, end = np.array(beam["start"], float), np.array(beam["end"], float)
        t = (end - start) / np.linalg.norm(end - start)
        e2 = np.array([-t[1], t[0]])
        along = round(np.linalg.norm(end - start) / d)
        across = round(float(beam["height"]) / d)
        i, j = np.divmod(np.arange(along * across), across)
        r = -0.5 * float(beam["height"]) + (j + 0.5) * d
        positions = start + np.outer((i + 0.5) * d, t) + np.outer(r, e2)
        keep = np.ones(len(i), bool)
        if args.mode == "shifted":
            positions = positions + 0.3 * d * t
        else:
            keep = j < across - 1
        self.declaration = Declaration(positions[keep], np.full(keep.sum(), d * d),
                                       np.zeros(keep.sum()))

    def declare(self):
        return self.declaration


if __name__ == "__main__":
    sys.exit(run(Role.STRUCTURE, WrongDeclaration, name="wrong-declaration",
                 add_arguments=lambda p: p.add_argument(
                     "--mode", choices=["shifted", "missing-layer"], required=True)))
