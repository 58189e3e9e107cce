"""Names, numbers and layouts of the wire contract (PROTOCOL.md §1, §3, §5)."""

import ctypes
import enum

PROTOCOL_VERSION = 1
MESSAGE_BYTES = 256
FLAG_FREE_SIDE = 1


class Role(enum.IntEnum):
    COUPLER = 1
    FLUID = 2
    STRUCTURE = 3

    @property
    def label(self):
        return self.name.lower()


class Command(enum.IntEnum):
    INITIALIZE = 1
    ITERATE = 2
    ACCEPT_STEP = 3
    FINISH = 4
    ABORT = 5


def readers(sender, command):
    """The roles that read `command` from `sender` (PROTOCOL.md §3, "read by"): only these
    are woken; an Abort, and anything unlisted, wakes both peers."""
    c, f, s = Role.COUPLER, Role.FLUID, Role.STRUCTURE
    table = {
        (c, Command.ITERATE): (f,),
        (f, Command.INITIALIZE): (c,), (f, Command.ACCEPT_STEP): (c,),
        (s, Command.ITERATE): (c,),
        (f, Command.ITERATE): (s, c),
        (s, Command.INITIALIZE): (f, c), (s, Command.ACCEPT_STEP): (f, c),
        (f, Command.FINISH): (c,), (s, Command.FINISH): (c,),
    }
    return table.get((Role(sender), Command(command)),
                     tuple(r for r in Role if r != Role(sender)))


class Status(enum.IntEnum):
    OK = 0
    VERSION_MISMATCH = 1
    DIMENSION_MISMATCH = 2
    COUNT_MISMATCH = 3
    NON_FINITE = 4
    NOT_CONVERGED = 5
    DIVERGED = 6
    PEER_LOST = 7
    SOLVER_ERROR = 8
    PROTOCOL_ERROR = 9
    INTERRUPTED = 10


def status_name(code):
    try:
        return Status(code).name
    except ValueError:
        return str(code)


# Service and port settings, identical in every process (PROTOCOL.md §1).
MAX_PUBLISHERS, MAX_SUBSCRIBERS, SUBSCRIBER_BUFFER, SUBSCRIBER_BORROWED = 1, 3, 16, 8
MAX_NODES, MAX_NOTIFIERS, MAX_LISTENERS, INITIAL_SLICE_LEN = 4, 3, 1, 4096


class FsiHeader(ctypes.Structure):
    """The user header of every message: #[repr(C)], 328 bytes, alignment 8."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("sender", ctypes.c_uint32),
        ("command", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("dimension", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("count", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("iteration", ctypes.c_uint64),
        ("time", ctypes.c_double),
        ("dt", ctypes.c_double),
        ("compute_seconds", ctypes.c_double),
        ("message", ctypes.c_uint8 * MESSAGE_BYTES),
    ]

    @staticmethod
    def type_name():
        return "FsiHeader"

    def text(self):
        return bytes(self.message).split(b"\0", 1)[0].decode("utf-8", "replace")

    def set_text(self, text):
        """Stores `text` as UTF-8, cut to 256 bytes at a character boundary."""
        data = text.encode("utf-8")[:MESSAGE_BYTES]
        while data:
            try:
                data.decode("utf-8")
                break
            except UnicodeDecodeError:
                data = data[:-1]
        ctypes.memset(ctypes.addressof(self.message), 0, MESSAGE_BYTES)
        ctypes.memmove(ctypes.addressof(self.message), data, len(data))

    def describe(self):
        return (f"{_name(Command, self.command)} from {_name(Role, self.sender)} "
                f"(step {self.step}, iteration {self.iteration})")


def _name(kind, value):
    try:
        return kind(value).name
    except ValueError:
        return str(value)


HEADER_BYTES = ctypes.sizeof(FsiHeader)
assert HEADER_BYTES == 328, HEADER_BYTES
assert ctypes.alignment(FsiHeader) == 8
assert FsiHeader.count.offset == 24 and FsiHeader.message.offset == 72
