"""The message sequence of a participant (PROTOCOL.md §3, §4), for a solver that is only physics.

A structure solver implements

    declare()                        -> Declaration (its fictitious particles)
    iterate(info, forces)            -> velocities ũ, shape (N, D), from the step-start state
    accept(info, velocities)         -> (positions (N, D), volumes (N,)): commit the last iterate
    finish()                         -> flush outputs

and a fluid solver

    initialize(declaration)          -> None, or raise Refused("reason") to refuse it
    iterate(info, velocities)        -> forces on the fictitious particles, shape (N, D)
    accept(info, velocities, positions, volumes)   commit the last iterate
    finish()

`drive_structure` / `drive_fluid` run such a solver on an `Endpoint` until the coupler says
Finish. They check every buffer they receive (length, finite values) and every buffer the
solver returns, turn any exception of the solver into an Abort that names step and iteration,
and stop on a peer's Abort without answering it.
"""

import time
from dataclasses import dataclass

import numpy as np

from .transport import Failure, PeerAborted
from .wire import PROTOCOL_VERSION, Command, Role, Status


@dataclass(frozen=True)
class StepInfo:
    """Which step and iteration a message is about: `time` is t^{n+1}, `dt` the step size."""

    step: int
    iteration: int
    time: float
    dt: float

    @staticmethod
    def of(header):
        return StepInfo(int(header.step), int(header.iteration), float(header.time),
                        float(header.dt))


@dataclass
class Declaration:
    """A structure's fictitious particles: positions (N, D), volumes (N,), flags (N,)."""

    positions: np.ndarray
    volumes: np.ndarray
    flags: np.ndarray

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.volumes = np.asarray(self.volumes, dtype=np.float64).ravel()
        self.flags = np.asarray(self.flags).astype(np.uint32).ravel()
        if self.positions.ndim != 2 or self.positions.shape[1] not in (2, 3):
            raise ValueError(f"declared positions must have shape (N, 2) or (N, 3), "
                             f"not {self.positions.shape}")
        n = self.positions.shape[0]
        if self.volumes.size != n or self.flags.size != n:
            raise ValueError(f"declaration of {n} positions has {self.volumes.size} volumes "
                             f"and {self.flags.size} flags")

    @property
    def count(self):
        return self.positions.shape[0]

    @property
    def dimension(self):
        return self.positions.shape[1]

    def encode(self):
        return np.concatenate([self.positions.ravel(), self.volumes, self.flags.astype(float)])

    @staticmethod
    def decode(header, payload):
        """The declaration in a structure's Initialize; a `Failure` says why it is malformed."""
        d, n = int(header.dimension), int(header.count)
        if d not in (2, 3):
            raise Failure(Status.DIMENSION_MISMATCH, f"declared dimension {d} is not 2 or 3")
        if payload.size != n * (d + 2):
            raise Failure(Status.COUNT_MISMATCH, f"declaration of {n} particles in {d}D must "
                                                 f"hold {n * (d + 2)} values, has {payload.size}")
        bad = np.flatnonzero(~np.isfinite(payload))
        if bad.size:
            raise Failure(Status.NON_FINITE, f"declaration value {int(bad[0])} is not finite")
        return Declaration(payload[:n * d].reshape(n, d), payload[n * d:n * d + n],
                           payload[n * d + n:])


class Refused(Exception):
    """Raised by a fluid's `initialize` to refuse the declaration; the text says why."""


@dataclass
class Stats:
    steps: int = 0
    iterations: int = 0
    compute_seconds: float = 0.0


def check_version(message):
    if message.header.protocol_version != PROTOCOL_VERSION:
        raise Failure(Status.VERSION_MISMATCH, (
            f"{message.sender.label} speaks protocol version "
            f"{message.header.protocol_version}, this process version {PROTOCOL_VERSION}"))


def check_buffer(values, expected, what, sender, info):
    """A buffer of `expected` finite values (received or about to be sent), flattened."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size != expected:
        raise Failure(Status.PROTOCOL_ERROR, (
            f"{what} from the {sender.label} at step {info.step}, iteration {info.iteration}: "
            f"{values.size} values, expected {expected}"))
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise Failure(Status.NON_FINITE, (
            f"non-finite {what} from the {sender.label} solver at step {info.step}, iteration "
            f"{info.iteration} (value index {int(bad[0])})"))
    return values


def _call(role, info, method, *args):
    """The solver's method; an exception in it is a SolverError naming step and iteration."""
    try:
        return method(*args)
    except (Failure, PeerAborted):
        raise
    except Exception as e:
        raise Failure(Status.SOLVER_ERROR, f"{role.label} solver failed at step {info.step}, "
                                           f"iteration {info.iteration}: {e}") from e


def _from_coupler(*commands):
    return lambda m: m.sender == Role.COUPLER and m.command in commands


def _finish(endpoint, message, solver, stats):
    _call(endpoint.role, StepInfo.of(message.header), solver.finish)
    endpoint.mark_departed(*endpoint.peers)
    endpoint.send(endpoint.header(Command.FINISH, to=message.header))
    endpoint.linger([Role.COUPLER])
    return stats


def drive_structure(endpoint, solver):
    """Declares the solver's particles, then answers the coupler's run; returns `Stats`."""
    me, stats = Role.STRUCTURE, Stats()
    declaration = _call(me, StepInfo(0, 0, 0.0, 0.0), solver.declare)
    if not isinstance(declaration, Declaration):
        raise Failure(Status.SOLVER_ERROR, "declare() must return a Declaration")
    n, d = declaration.count, declaration.dimension
    header = endpoint.header(Command.INITIALIZE)
    header.dimension, header.count = d, n
    endpoint.send(header, check_buffer(declaration.encode(), n * (d + 2), "declaration", me,
                                       StepInfo(0, 0, 0.0, 0.0)))
    wanted = lambda m: ((m.sender == Role.FLUID and m.command == Command.ITERATE)
                        or _from_coupler(Command.ACCEPT_STEP, Command.FINISH)(m))
    while True:
        message = endpoint.receive(Role.COUPLER, wanted)
        check_version(message)
        started = time.perf_counter()
        info = StepInfo.of(message.header)
        if message.command == Command.FINISH:
            return _finish(endpoint, message, solver, stats)
        received = check_buffer(message.payload, n * d,
                                "forces" if message.command == Command.ITERATE else "velocities",
                                message.sender, info).reshape(n, d)
        if message.command == Command.ITERATE:
            out = check_buffer(_call(me, info, solver.iterate, info, received), n * d,
                               "velocities", me, info)
            stats.iterations += 1
        else:
            positions, volumes = _call(me, info, solver.accept, info, received)
            out = check_buffer(np.concatenate([np.ravel(positions), np.ravel(volumes)]),
                               n * d + n, "geometry", me, info)
            stats.steps += 1
        reply = endpoint.header(message.command, to=message.header)
        reply.compute_seconds = time.perf_counter() - started
        stats.compute_seconds += reply.compute_seconds
        endpoint.send(reply, out)


class HandshakeRefused(Exception):
    """The fluid refused the declaration; the refusal is the message, no Abort follows it."""


def _refuse(endpoint, to, status, text):
    reply = endpoint.header(Command.INITIALIZE, to=to)
    reply.status = status
    reply.set_text(text)
    endpoint.send(reply)
    endpoint.linger([Role.COUPLER])  # until the coupler has read it and stopped the run
    raise HandshakeRefused(text)


def drive_fluid(endpoint, solver, startup_timeout=60.0):
    """Checks and acknowledges the declaration, then answers the coupler's run."""
    me, stats = Role.FLUID, Stats()
    message = endpoint.receive(
        Role.STRUCTURE, lambda m: m.sender == Role.STRUCTURE and m.command == Command.INITIALIZE,
        timeout=startup_timeout)
    try:
        check_version(message)
        declaration = Declaration.decode(message.header, message.payload)
        solver.initialize(declaration)
    except Failure as e:
        _refuse(endpoint, message.header, e.status, str(e))
    except Exception as e:  # Refused, or anything else the solver raised while checking
        _refuse(endpoint, message.header, Status.SOLVER_ERROR,
                f"fluid refused the declaration: {e}")
    n, d = declaration.count, declaration.dimension
    endpoint.send(endpoint.header(Command.INITIALIZE, to=message.header))
    while True:
        message = endpoint.receive(Role.COUPLER, _from_coupler(
            Command.ITERATE, Command.ACCEPT_STEP, Command.FINISH))
        check_version(message)
        info = StepInfo.of(message.header)
        if message.command == Command.FINISH:
            return _finish(endpoint, message, solver, stats)
        velocities = check_buffer(message.payload, n * d, "velocities", Role.COUPLER,
                                  info).reshape(n, d)
        if message.command == Command.ITERATE:
            started = time.perf_counter()
            out = check_buffer(_call(me, info, solver.iterate, info, velocities), n * d,
                               "forces", me, info)
            stats.iterations += 1
        else:
            step = message.header.step
            geometry = endpoint.receive(Role.STRUCTURE, lambda m: (
                m.sender == Role.STRUCTURE and m.command == Command.ACCEPT_STEP
                and m.header.step == step))
            check_version(geometry)
            geometry = check_buffer(geometry.payload, n * d + n, "geometry", Role.STRUCTURE, info)
            started = time.perf_counter()
            _call(me, info, solver.accept, info, velocities,
                  geometry[:n * d].reshape(n, d), geometry[n * d:])
            out = None
            stats.steps += 1
        reply = endpoint.header(message.command, to=message.header)
        reply.compute_seconds = time.perf_counter() - started
        stats.compute_seconds += reply.compute_seconds
        endpoint.send(reply, out)
