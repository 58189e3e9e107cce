"""A participant of the SPH-FEM coupling protocol (PROTOCOL.md, version 1) over iceoryx2.

The library implements the protocol once — services, handshake, iteration loop, accept,
finish, abort, dead- and hung-peer detection, signals, the 0.10.0 binding's slice-length bug —
so that a replacement solver is its physics plus one call:

    from fsi_participant import Declaration, Role, run

    class MyBeam:
        def __init__(self, scene, args): ...
        def declare(self): return Declaration(positions, volumes, flags)
        def iterate(self, info, forces): return velocities
        def accept(self, info, velocities): return positions, volumes
        def finish(self): ...

    sys.exit(run(Role.STRUCTURE, MyBeam, name="my-beam"))
"""

from .outputs import ProbeWriter, write_json
from .participant import (
    Declaration, HandshakeRefused, Refused, Stats, StepInfo, check_buffer, drive_fluid,
    drive_structure,
)
from .cli import load_scene, logger, output_directory, run
from .transport import Endpoint, Failure, PeerAborted
from .wire import FLAG_FREE_SIDE, PROTOCOL_VERSION, Command, FsiHeader, Role, Status

__all__ = [
    "Command", "Declaration", "Endpoint", "FLAG_FREE_SIDE", "Failure", "FsiHeader",
    "HandshakeRefused", "PROTOCOL_VERSION", "PeerAborted", "ProbeWriter", "Refused", "Role",
    "Stats", "Status", "StepInfo", "check_buffer", "drive_fluid", "drive_structure",
    "load_scene", "logger", "output_directory", "run", "write_json",
]
