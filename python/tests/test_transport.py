"""The library over real iceoryx2 services: three endpoints of one run in one process.

The fluid and the structure are driven by the library's loops with toy solvers, the coupler's
side is scripted here; a second test closes a peer without Finish and expects it to be found
lost within the liveness period.
"""

import os
import threading
import time
import unittest

import numpy as np

import iceoryx2 as iox2

from fsi_participant import (
    Command, Declaration, Endpoint, Failure, Role, Status, drive_fluid, drive_structure,
)

iox2.set_log_level(iox2.LogLevel.Error)


def run_id(tag):
    return f"pytest-{tag}-{os.getpid()}-{time.monotonic_ns() % 1_000_000}"


class Beam:
    def declare(self):
        return Declaration([[0.0, 0.0], [1.0, 0.0]], [1.0, 1.0], [0, 0])

    def iterate(self, info, forces):
        return forces / 2.0

    def accept(self, info, velocities):
        return np.full((2, 2), float(info.step)), np.full(2, 0.5)

    def finish(self):
        pass


class Fluid:
    def initialize(self, declaration):
        self.count = declaration.count

    def iterate(self, info, velocities):
        return -2.0 * velocities

    def accept(self, info, velocities, positions, volumes):
        self.last = (positions.copy(), volumes.copy())

    def finish(self):
        pass


def in_thread(target):
    result = {}

    def body():
        try:
            result["value"] = target()
        except BaseException as e:  # reported by the test
            result["error"] = e

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread, result


class RealTransport(unittest.TestCase):
    def test_a_step_through_three_endpoints(self):
        rid = run_id("step")
        fluid = Fluid()

        def participant(role, drive, solver):
            with Endpoint(role, rid, startup_timeout=10, reply_timeout=10) as endpoint:
                return drive(endpoint, solver)

        threads = [in_thread(lambda: participant(Role.STRUCTURE, drive_structure, Beam())),
                   in_thread(lambda: participant(Role.FLUID, drive_fluid, fluid))]
        with Endpoint(Role.COUPLER, rid, startup_timeout=10, reply_timeout=10) as coupler:
            take = lambda sender, command: coupler.receive(
                sender, lambda m: m.sender == sender and m.command == command)
            declaration = take(Role.STRUCTURE, Command.INITIALIZE)
            self.assertEqual((declaration.header.dimension, declaration.header.count), (2, 2))
            ack = take(Role.FLUID, Command.INITIALIZE)
            self.assertEqual(ack.header.status, Status.OK)
            h = coupler.header(Command.ITERATE, to=declaration.header)
            h.step, h.iteration, h.time, h.dt = 1, 0, 0.01, 0.01
            coupler.send(h, np.array([1.0, 2.0, 3.0, 4.0]))
            forces = take(Role.FLUID, Command.ITERATE)
            np.testing.assert_array_equal(forces.payload, [-2, -4, -6, -8])
            velocities = take(Role.STRUCTURE, Command.ITERATE)
            np.testing.assert_array_equal(velocities.payload, [-1, -2, -3, -4])
            self.assertEqual(velocities.header.step, 1)
            h.command = Command.ACCEPT_STEP
            coupler.send(h, velocities.payload)
            geometry = take(Role.STRUCTURE, Command.ACCEPT_STEP)
            np.testing.assert_array_equal(geometry.payload, [1, 1, 1, 1, 0.5, 0.5])
            take(Role.FLUID, Command.ACCEPT_STEP)
            h.command = Command.FINISH
            coupler.send(h)
            coupler.mark_departed(Role.FLUID, Role.STRUCTURE)
            take(Role.STRUCTURE, Command.FINISH)
            take(Role.FLUID, Command.FINISH)
        for thread, result in threads:
            thread.join(5)
            self.assertNotIn("error", result, result.get("error"))
            self.assertEqual(result["value"].steps, 1)
        np.testing.assert_array_equal(fluid.last[1], [0.5, 0.5])

    def test_a_peer_that_leaves_without_finish_is_lost(self):
        rid = run_id("lost")
        ready = threading.Event()

        def short_lived():
            with Endpoint(Role.FLUID, rid, startup_timeout=10):
                ready.wait(10)

        threads = [in_thread(short_lived),
                   in_thread(lambda: Endpoint(Role.STRUCTURE, rid, startup_timeout=10))]
        with Endpoint(Role.COUPLER, rid, startup_timeout=10, reply_timeout=30) as coupler:
            threads[1][0].join(10)
            structure = threads[1][1]["value"]
            ready.set()  # the fluid closes its ports now, without a Finish
            started = time.monotonic()
            with self.assertRaises(Failure) as caught:
                coupler.receive(Role.FLUID, lambda m: False)
            waited = time.monotonic() - started
            structure.close()
        self.assertEqual(caught.exception.status, Status.PEER_LOST)
        self.assertIn("lost participant `fluid`", str(caught.exception))
        self.assertLess(waited, 1.5)  # liveness every 300 ms, far below the 30 s reply timeout


if __name__ == "__main__":
    unittest.main()
