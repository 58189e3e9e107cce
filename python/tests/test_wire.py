"""The header layout and the declaration encoding against PROTOCOL.md §1 and §3."""

import unittest

import numpy as np

from fsi_participant import Declaration, Failure, FsiHeader, Status
from fsi_participant.wire import HEADER_BYTES, MESSAGE_BYTES, Command, Role, readers


class HeaderLayout(unittest.TestCase):
    def test_offsets_are_those_of_the_protocol_table(self):
        offsets = {"protocol_version": 0, "sender": 4, "command": 8, "status": 12,
                   "dimension": 16, "reserved": 20, "count": 24, "step": 32, "iteration": 40,
                   "time": 48, "dt": 56, "compute_seconds": 64, "message": 72}
        for field, offset in offsets.items():
            self.assertEqual(getattr(FsiHeader, field).offset, offset, field)
        self.assertEqual(HEADER_BYTES, 328)
        self.assertEqual(FsiHeader.type_name(), "FsiHeader")

    def test_text_is_cut_at_a_character_boundary(self):
        h = FsiHeader()
        h.set_text("é" * 200)  # 400 bytes of two-byte characters
        self.assertEqual(h.text(), "é" * (MESSAGE_BYTES // 2))
        h.set_text("x" * 255 + "é")  # the last character does not fit whole
        self.assertEqual(h.text(), "x" * 255)
        h.set_text("short")
        self.assertEqual(h.text(), "short")  # the earlier bytes are cleared


class DeclarationEncoding(unittest.TestCase):
    def header(self, dimension, count):
        h = FsiHeader()
        h.dimension, h.count = dimension, count
        return h

    def test_round_trip(self):
        d = Declaration(np.arange(6.0).reshape(3, 2), [1e-4] * 3, [0, 1, 0])
        back = Declaration.decode(self.header(2, 3), d.encode())
        np.testing.assert_array_equal(back.positions, d.positions)
        np.testing.assert_array_equal(back.volumes, d.volumes)
        np.testing.assert_array_equal(back.flags, [0, 1, 0])
        self.assertEqual(d.encode().size, 3 * (2 + 2))

    def test_malformed_declarations_are_refused_with_their_status(self):
        good = Declaration(np.zeros((2, 3)), [1.0, 1.0], [0, 0]).encode()
        cases = [(self.header(4, 2), good, Status.DIMENSION_MISMATCH, "dimension 4"),
                 (self.header(3, 3), good, Status.COUNT_MISMATCH, "must hold 15 values, has 10"),
                 (self.header(3, 2), np.where(np.arange(10) == 7, np.nan, good),
                  Status.NON_FINITE, "value 7")]
        for header, payload, status, text in cases:
            with self.assertRaises(Failure) as caught:
                Declaration.decode(header, payload)
            self.assertEqual(caught.exception.status, status)
            self.assertIn(text, str(caught.exception))

    def test_inconsistent_declarations_are_caught_by_the_sender(self):
        with self.assertRaises(ValueError):
            Declaration(np.zeros((3, 2)), [1.0, 1.0], [0, 0, 0])
        with self.assertRaises(ValueError):
            Declaration(np.zeros((3, 4)), [1.0] * 3, [0] * 3)


class Readers(unittest.TestCase):
    def test_only_the_readers_of_section_3_are_woken(self):
        c, f, s = Role.COUPLER, Role.FLUID, Role.STRUCTURE
        table = {
            (s, Command.INITIALIZE): {f, c}, (f, Command.INITIALIZE): {c},
            (c, Command.ITERATE): {f}, (f, Command.ITERATE): {s, c}, (s, Command.ITERATE): {c},
            (c, Command.ACCEPT_STEP): {f, s}, (s, Command.ACCEPT_STEP): {f, c},
            (f, Command.ACCEPT_STEP): {c}, (c, Command.FINISH): {f, s},
            (f, Command.FINISH): {c}, (s, Command.FINISH): {c},
        }
        for (sender, command), woken in table.items():
            self.assertEqual(set(readers(sender, command)), woken, (sender, command))
        for sender in Role:
            self.assertEqual(set(readers(sender, Command.ABORT)), set(Role) - {sender})


if __name__ == "__main__":
    unittest.main()
