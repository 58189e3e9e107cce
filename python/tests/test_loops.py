"""The message sequences of drive_structure and drive_fluid, on a scripted endpoint."""

import unittest

import numpy as np

from fsi_participant import (
    Command, Declaration, Failure, FsiHeader, HandshakeRefused, PROTOCOL_VERSION, Refused, Role,
    Status, drive_fluid, drive_structure,
)
from fsi_participant.transport import Message


def message(sender, command, payload=(), step=0, iteration=0, dimension=2, count=2,
            version=PROTOCOL_VERSION):
    h = FsiHeader()
    h.protocol_version, h.sender, h.command = version, sender, command
    h.step, h.iteration, h.dimension, h.count = step, iteration, dimension, count
    h.time, h.dt = step * 0.1, 0.1
    return Message(Role(sender), h, np.asarray(payload, dtype=float))


class ScriptedEndpoint:
    """Delivers the scripted messages in any order a receive asks for; records what is sent."""

    def __init__(self, role, script):
        self.role, self.script, self.sent, self.lingered = role, list(script), [], []
        self.peers = {r: None for r in Role if r != role}

    def header(self, command, to=None):
        h = FsiHeader()
        h.protocol_version, h.sender, h.command = PROTOCOL_VERSION, self.role, command
        if to is not None:
            for field in ("dimension", "count", "step", "iteration", "time", "dt"):
                setattr(h, field, getattr(to, field))
        return h

    def send(self, header, payload=None):
        self.sent.append((header, np.zeros(0) if payload is None else np.ravel(payload)))

    def receive(self, expected, accept, timeout=None):
        for i, m in enumerate(self.script):
            if accept(m):
                return self.script.pop(i)
        raise AssertionError("the loop waited for a message the script does not hold")

    def mark_departed(self, *roles):
        pass

    def linger(self, roles):
        self.lingered.append(list(roles))


class Beam:
    """Two particles; ũ = forces / 2, geometry from the step number."""

    def __init__(self, fail=None):
        self.fail, self.accepted, self.finished = fail, [], False

    def declare(self):
        return Declaration([[0.0, 0.0], [1.0, 0.0]], [1.0, 1.0], [0, 1])

    def iterate(self, info, forces):
        if self.fail == "raise" and info.iteration == 1:
            raise ValueError("matrix is singular")
        if self.fail == "nan":
            return np.full_like(forces, np.nan)
        return forces / 2.0

    def accept(self, info, velocities):
        self.accepted.append((info.step, velocities.copy()))
        return np.full((2, 2), float(info.step)), np.ones(2)

    def finish(self):
        self.finished = True


C, F, S = Role.COUPLER, Role.FLUID, Role.STRUCTURE
IT, ACC, FIN, INIT = Command.ITERATE, Command.ACCEPT_STEP, Command.FINISH, Command.INITIALIZE


class StructureLoop(unittest.TestCase):
    def test_a_step_then_finish(self):
        script = [message(F, IT, [2, 4, 6, 8], step=1), message(F, IT, [4, 4, 4, 4], step=1,
                                                                  iteration=1),
                  message(C, ACC, [1, 1, 1, 1], step=1), message(C, FIN, step=1)]
        endpoint, beam = ScriptedEndpoint(S, script), Beam()
        stats = drive_structure(endpoint, beam)
        commands = [h.command for h, _ in endpoint.sent]
        self.assertEqual(commands, [INIT, IT, IT, ACC, FIN])
        declaration = endpoint.sent[0]
        self.assertEqual((declaration[0].dimension, declaration[0].count), (2, 2))
        np.testing.assert_array_equal(declaration[1], [0, 0, 1, 0, 1, 1, 0, 1])
        np.testing.assert_array_equal(endpoint.sent[1][1], [1, 2, 3, 4])
        self.assertEqual(endpoint.sent[2][0].iteration, 1)  # a reply copies the step info
        self.assertAlmostEqual(endpoint.sent[2][0].time, 0.1)
        np.testing.assert_array_equal(endpoint.sent[3][1], [1, 1, 1, 1, 1, 1])
        np.testing.assert_array_equal(beam.accepted[0][1], [[1, 1], [1, 1]])
        self.assertTrue(beam.finished)
        self.assertEqual(endpoint.lingered, [[C]])
        self.assertEqual((stats.steps, stats.iterations), (1, 2))

    def failure(self, script, beam=None):
        with self.assertRaises(Failure) as caught:
            drive_structure(ScriptedEndpoint(S, script), beam or Beam())
        return caught.exception

    def test_received_buffers_are_checked(self):
        e = self.failure([message(F, IT, [1, 2, 3], step=1)])
        self.assertEqual(e.status, Status.PROTOCOL_ERROR)
        self.assertIn("forces from the fluid at step 1, iteration 0: 3 values, expected 4", str(e))
        e = self.failure([message(F, IT, [1, np.inf, 3, 4], step=3, iteration=2)])
        self.assertEqual(e.status, Status.NON_FINITE)
        self.assertIn("non-finite forces from the fluid solver at step 3, iteration 2 "
                      "(value index 1)", str(e))
        e = self.failure([message(F, IT, [1, 2, 3, 4], step=1, version=2)])
        self.assertEqual(e.status, Status.VERSION_MISMATCH)

    def test_solver_failures_name_step_and_iteration(self):
        e = self.failure([message(F, IT, [1, 2, 3, 4], step=2),
                          message(F, IT, [1, 2, 3, 4], step=2, iteration=1)], Beam("raise"))
        self.assertEqual(e.status, Status.SOLVER_ERROR)
        self.assertIn("structure solver failed at step 2, iteration 1: matrix is singular", str(e))
        e = self.failure([message(F, IT, [1, 2, 3, 4], step=1)], Beam("nan"))
        self.assertEqual(e.status, Status.NON_FINITE)
        self.assertIn("non-finite velocities from the structure solver", str(e))


class Column:
    """Forces = −2 u; records what it is told."""

    def __init__(self, refuse=False):
        self.refuse, self.accepted = refuse, []

    def initialize(self, declaration):
        if self.refuse:
            raise Refused("particle 1 is off the lattice")
        self.count = declaration.count

    def iterate(self, info, velocities):
        return -2.0 * velocities

    def accept(self, info, velocities, positions, volumes):
        self.accepted.append((info.step, positions.copy(), volumes.copy()))

    def finish(self):
        pass


DECLARATION = Declaration([[0.0, 0.0], [1.0, 0.0]], [1.0, 1.0], [0, 1]).encode()


class FluidLoop(unittest.TestCase):
    def test_accept_waits_for_the_structure_geometry_of_its_step(self):
        script = [message(S, INIT, DECLARATION),
                  message(C, IT, [1, 2, 3, 4], step=1),
                  message(S, ACC, [9] * 6, step=2),  # a later step's geometry is not taken
                  message(S, ACC, [5, 5, 5, 5, 2, 2], step=1),
                  message(C, ACC, [1, 2, 3, 4], step=1), message(C, FIN, step=1)]
        endpoint, column = ScriptedEndpoint(F, script), Column()
        drive_fluid(endpoint, column)
        self.assertEqual([h.command for h, _ in endpoint.sent], [INIT, IT, ACC, FIN])
        self.assertEqual(endpoint.sent[0][0].status, Status.OK)
        self.assertEqual((endpoint.sent[0][0].dimension, endpoint.sent[0][0].count), (2, 2))
        np.testing.assert_array_equal(endpoint.sent[1][1], [-2, -4, -6, -8])
        step, positions, volumes = column.accepted[0]
        self.assertEqual(step, 1)
        np.testing.assert_array_equal(positions, [[5, 5], [5, 5]])
        np.testing.assert_array_equal(volumes, [2, 2])

    def test_a_refusal_is_sent_once_as_the_fluid_initialize(self):
        endpoint = ScriptedEndpoint(F, [message(S, INIT, DECLARATION)])
        with self.assertRaises(HandshakeRefused):
            drive_fluid(endpoint, Column(refuse=True))
        self.assertEqual(len(endpoint.sent), 1)
        header = endpoint.sent[0][0]
        self.assertEqual((header.command, header.status), (INIT, Status.SOLVER_ERROR))
        self.assertEqual(header.text(),
                         "fluid refused the declaration: particle 1 is off the lattice")
        self.assertEqual(endpoint.lingered, [[C]])  # stays until the coupler has read it

    def test_a_malformed_declaration_is_refused_with_its_status(self):
        endpoint = ScriptedEndpoint(F, [message(S, INIT, DECLARATION[:-1])])
        with self.assertRaises(HandshakeRefused):
            drive_fluid(endpoint, Column())
        self.assertEqual(endpoint.sent[0][0].status, Status.COUNT_MISMATCH)


if __name__ == "__main__":
    unittest.main()
