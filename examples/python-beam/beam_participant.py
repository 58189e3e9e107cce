#!/usr/bin/env python3
"""An external structure participant: a clamped Euler–Bernoulli plate strip in Python.

It speaks the coupling protocol of PROTOCOL.md (version 1) over iceoryx2 and nothing else: it
needs only the `iceoryx2` package from PyPI (0.10.0) and numpy, and shares no code with the
Rust workspace. It replaces `structure-solver` in a run:

    scripts/run --structure-cmd "$(scripts/python-env) examples/python-beam/beam_participant.py"

Model (see README.md beside this file): one straight beam of the scene's [structure] section,
Euler–Bernoulli (no shear deformation, no rotary inertia, no axial motion), cubic Hermite
finite elements with consistent mass, Newmark average acceleration (β = (1−α)²/4, γ = ½ − α;
`integrator = "hht"` evaluates the forces at t_{n+1+α}). Plate option: bending stiffness
D = E h³ / (12 (1 − ν²)) per unit width. The fictitious particles are the ones
`structure-solver` declares (same lattice, order, volumes and flags), so the fluid sees the
same body.

Inputs: --scene / FSI_SCENE (the resolved scene that scripts/run writes into the output
directory: overrides applied, every default filled in), --run-id / FSI_RUN_ID, --out /
FSI_OUT. Outputs in the output
directory: probes.csv (`time,<probe names>`, one row per accepted step) and
structure-summary.json (static answers, as structure-solver writes them).
"""

import argparse
import ctypes
import json
import math
import os
import re
import signal
import sys
import time
import tomllib
from collections import deque
from pathlib import Path

import numpy as np

import iceoryx2 as iox2

# --------------------------------------------------------------------------------------------
# The wire contract (PROTOCOL.md §1, §3, §5)

PROTOCOL_VERSION = 1
COUPLER, FLUID, STRUCTURE = 1, 2, 3
ROLE_NAME = {COUPLER: "coupler", FLUID: "fluid", STRUCTURE: "structure"}
INITIALIZE, ITERATE, ACCEPT_STEP, FINISH, ABORT = 1, 2, 3, 4, 5
COMMAND_NAME = {1: "Initialize", 2: "Iterate", 3: "AcceptStep", 4: "Finish", 5: "Abort"}
STATUS_NAME = {
    0: "Ok", 1: "VersionMismatch", 2: "DimensionMismatch", 3: "CountMismatch",
    4: "NonFinite", 5: "NotConverged", 6: "Diverged", 7: "PeerLost", 8: "SolverError",
    9: "ProtocolError", 10: "Interrupted",
}
VERSION_MISMATCH, NON_FINITE, PEER_LOST, SOLVER_ERROR, PROTOCOL_ERROR, INTERRUPTED = 1, 4, 7, 8, 9, 10
FLAG_FREE_SIDE = 1
MESSAGE_BYTES = 256

# Service settings, identical in every process (PROTOCOL.md §1).
MAX_PUBLISHERS, MAX_SUBSCRIBERS, SUBSCRIBER_BUFFER, SUBSCRIBER_BORROWED = 1, 3, 16, 8
MAX_NODES, MAX_NOTIFIERS, MAX_LISTENERS, INITIAL_SLICE_LEN = 4, 3, 1, 4096

POLL = 0.1           # s: longest timed wait (PROTOCOL.md §2)
CLEANUP_EVERY = 3    # polls: dead-node cleanup and publisher check every 300 ms
LINGER = 2.0         # s: longest stay after a last message
STASH_LIMIT = SUBSCRIBER_BORROWED - 2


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
        raw = bytes(self.message)
        return raw.split(b"\0", 1)[0].decode("utf-8", "replace")

    def set_text(self, text):
        data = text.encode("utf-8")[:MESSAGE_BYTES]
        while data:  # cut at a character boundary
            try:
                data.decode("utf-8")
                break
            except UnicodeDecodeError:
                data = data[:-1]
        ctypes.memset(ctypes.addressof(self.message), 0, MESSAGE_BYTES)
        ctypes.memmove(ctypes.addressof(self.message), data, len(data))


assert ctypes.sizeof(FsiHeader) == 328, ctypes.sizeof(FsiHeader)
assert ctypes.alignment(FsiHeader) == 8
assert FsiHeader.message.offset == 72 and FsiHeader.count.offset == 24


def log(text):
    print(f"[python-beam] {text}", file=sys.stderr, flush=True)


class Failure(Exception):
    """Stops the run: an Abort with `status` and the text goes to both peers."""

    def __init__(self, status, text):
        super().__init__(text)
        self.status = status


class PeerAborted(Exception):
    """A peer sent Abort: stop with a non-zero status, do not answer."""

    def __init__(self, by, status, text):
        super().__init__(
            f"run aborted by `{ROLE_NAME.get(by, by)}` ({STATUS_NAME.get(status, status)}): {text}")


# --------------------------------------------------------------------------------------------
# Transport (PROTOCOL.md §2)

_signalled = []


def _on_signal(signum, _frame):
    _signalled.append(signum)


class Peer:
    def __init__(self, role):
        self.role = role
        self.data = None
        self.subscriber = None
        self.wake = None
        self.notifier = None
        self.departed = False  # said Finish or Abort: its leaving is expected
        self.stash = deque()   # (header, payload) that arrived before they were wanted


class Endpoint:
    """Node, own publisher and wake listener, a subscriber and notifier per peer."""

    def __init__(self, run_id, startup_timeout, reply_timeout):
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", run_id or ""):
            raise Failure(PROTOCOL_ERROR,
                          f"run id `{run_id}` must be 1-64 characters of A-Z, a-z, 0-9, '-', '_'")
        self.run_id = run_id
        self.reply_timeout = reply_timeout
        self.ports = []  # deleted first, in reverse order of creation
        self.node = None
        self.peers = {}
        try:
            self._create()
        except Exception:
            self.close()
            raise
        self._wait_for_peers(startup_timeout)

    # -- set-up ---------------------------------------------------------------------------
    def _name(self, role, kind):
        return iox2.ServiceName.new(f"fsi/{self.run_id}/{ROLE_NAME[role]}/{kind}")

    def _open_data(self, role):
        return (self.node.service_builder(self._name(role, "data"))
                .publish_subscribe(iox2.Slice[ctypes.c_double])
                .user_header(FsiHeader)
                .max_publishers(MAX_PUBLISHERS)
                .max_subscribers(MAX_SUBSCRIBERS)
                .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
                .subscriber_max_borrowed_samples(SUBSCRIBER_BORROWED)
                .history_size(0)
                .max_nodes(MAX_NODES)
                .open_or_create())

    def _open_wake(self, role):
        return (self.node.service_builder(self._name(role, "wake"))
                .event()
                .max_notifiers(MAX_NOTIFIERS)
                .max_listeners(MAX_LISTENERS)
                .max_nodes(MAX_NODES)
                .open_or_create())

    def _create(self):
        # Signals are handled by Python (a flag checked after every timed wait), not by iceoryx2.
        self.node = (iox2.NodeBuilder.new()
                     .name(iox2.NodeName.new(f"fsi-{self.run_id}-structure"))
                     .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                     .create(iox2.ServiceType.Ipc))
        self.own_data = self._open_data(STRUCTURE)
        self.publisher = (self.own_data.publisher_builder()
                          .initial_max_slice_len(INITIAL_SLICE_LEN)
                          .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                          .create())
        self.ports.append(self.publisher)
        self.own_wake = self._open_wake(STRUCTURE)
        self.listener = self.own_wake.listener_builder().create()
        self.ports.append(self.listener)
        for role in (COUPLER, FLUID):
            peer = Peer(role)
            peer.data = self._open_data(role)
            peer.subscriber = peer.data.subscriber_builder().buffer_size(SUBSCRIBER_BUFFER).create()
            self.ports.append(peer.subscriber)
            peer.wake = self._open_wake(role)
            peer.notifier = peer.wake.notifier_builder().create()
            self.ports.append(peer.notifier)
            self.peers[role] = peer

    def close(self):
        """Ports first, then the services and the node (PROTOCOL.md §2, Leaving)."""
        for port in reversed(self.ports):
            try:
                port.delete()
            except Exception:
                pass
        self.ports = []
        for peer in self.peers.values():
            peer.subscriber = peer.notifier = peer.data = peer.wake = None
        self.peers = {}
        self.publisher = self.listener = self.own_data = self.own_wake = None
        self.node = None

    # -- liveness ---------------------------------------------------------------------------
    @staticmethod
    def check_signal():
        if _signalled:
            raise Failure(INTERRUPTED, "interrupted by a signal")

    def _publishers(self, peer):
        return peer.data.dynamic_config.number_of_publishers

    def check_peers(self):
        """A peer whose process is gone; the cleanup also removes its stale shared memory."""
        try:
            self.node.try_cleanup_dead_nodes()
        except Exception:
            pass
        for peer in self.peers.values():
            if not peer.departed and self._publishers(peer) == 0:
                return Failure(PEER_LOST,
                               f"lost participant `{ROLE_NAME[peer.role]}`: its process is gone")
        return None

    def _wait_for_peers(self, timeout):
        start = time.monotonic()
        seen = set()
        while True:
            missing = []
            for peer in self.peers.values():
                if self._publishers(peer) < 1:
                    missing.append(peer.role)
                else:
                    seen.add(peer.role)
            if not missing and self.own_data.dynamic_config.number_of_subscribers >= 2:
                return
            self._take_early_messages()
            gone = [r for r in missing if r in seen]
            if gone:
                raise Failure(PEER_LOST,
                              f"lost participant `{ROLE_NAME[gone[0]]}`: its process is gone")
            if time.monotonic() - start > timeout:
                names = ", ".join(ROLE_NAME[r] for r in (missing or [COUPLER, FLUID]))
                raise Failure(PEER_LOST,
                              f"participant(s) {names} did not connect within {timeout} s")
            self.check_signal()
            time.sleep(0.005)

    # -- receiving --------------------------------------------------------------------------
    @staticmethod
    def _take(sample):
        """Copies header and payload out of shared memory and releases the sample.

        iceoryx2 0.10.0's Python binding reports the slice length in bytes (upstream issue
        #1533): the element count comes from the sample header instead.
        """
        header = FsiHeader.from_buffer_copy(
            (ctypes.c_char * ctypes.sizeof(FsiHeader)).from_address(sample.user_header_ptr))
        n = sample.header.number_of_elements
        if n:
            view = np.ctypeslib.as_array((ctypes.c_double * n).from_address(sample.payload_ptr))
            payload = np.array(view, dtype=np.float64)  # copy before release
        else:
            payload = np.zeros(0)
        sample.delete()
        return header, payload

    def _take_early_messages(self):
        for peer in self.peers.values():
            while (sample := peer.subscriber.receive()) is not None:
                header, payload = self._take(sample)
                if header.command == ABORT:
                    peer.departed = True
                    raise PeerAborted(peer.role, header.status, header.text())
                if len(peer.stash) < STASH_LIMIT:
                    peer.stash.append((header, payload))

    @staticmethod
    def ignored(role, header):
        """Messages the structure never reads (PROTOCOL.md §3)."""
        if role == COUPLER:
            return header.command not in (ACCEPT_STEP, FINISH)
        return header.command != ITERATE

    def receive(self, expected, accept, timeout=None):
        """The next message `accept(role, header)` selects, as (role, header, payload)."""
        timeout = self.reply_timeout if timeout is None else timeout
        for peer in self.peers.values():
            for i, (header, payload) in enumerate(peer.stash):
                if accept(peer.role, header):
                    del peer.stash[i]
                    return peer.role, header, payload
        start = time.monotonic()
        polls = 0
        lost = None
        while True:
            for peer in self.peers.values():
                while (sample := peer.subscriber.receive()) is not None:
                    header, payload = self._take(sample)
                    if header.command == ABORT:
                        peer.departed = True
                        raise PeerAborted(peer.role, header.status, header.text())
                    if header.command == FINISH:
                        peer.departed = True
                    if accept(peer.role, header):
                        return peer.role, header, payload
                    if not self.ignored(peer.role, header):
                        if len(peer.stash) >= STASH_LIMIT:
                            raise Failure(PROTOCOL_ERROR, (
                                f"more than {STASH_LIMIT} unexpected messages from "
                                f"{ROLE_NAME[peer.role]} (last: command {header.command}, "
                                f"step {header.step}, iteration {header.iteration})"))
                        peer.stash.append((header, payload))
            # A lost peer is reported after one more pass, so that its last messages are read.
            if lost is not None:
                raise lost
            try:
                self.listener.timed_wait(iox2.Duration.from_secs_f64(POLL))
            except iox2.ListenerWaitError:
                pass  # InterruptSignal: a signal arrived during the wait; the flag says which
            self.check_signal()
            polls += 1
            if polls % CLEANUP_EVERY == 0:
                lost = self.check_peers()
            if time.monotonic() - start > timeout:
                raise Failure(PEER_LOST, f"participant `{ROLE_NAME[expected]}` did not answer "
                                         f"within {timeout} s")

    # -- sending ----------------------------------------------------------------------------
    def header(self, command):
        h = FsiHeader()
        h.protocol_version = PROTOCOL_VERSION
        h.sender = STRUCTURE
        h.command = command
        return h

    def reply_header(self, command, to):
        h = self.header(command)
        for field in ("dimension", "count", "step", "iteration", "time", "dt"):
            setattr(h, field, getattr(to, field))
        return h

    def send(self, header, payload=None):
        """Loans a slice, writes the payload into it, sets the header, sends, wakes both peers."""
        n = 0 if payload is None else int(payload.size)
        sample = self.publisher.loan_slice_uninit(n)
        if n:
            view = np.ctypeslib.as_array((ctypes.c_double * n).from_address(sample.payload_ptr))
            view[:] = payload.ravel()
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), ctypes.sizeof(FsiHeader))
        sample.assume_init().send()
        for peer in self.peers.values():
            try:
                peer.notifier.notify()
            except Exception:
                pass  # a peer that is gone is found by the liveness check

    def mark_departed(self, role):
        self.peers[role].departed = True

    def linger(self, roles, limit=LINGER):
        """Stays until the peers `roles` have left or aborted (their readers are done)."""
        start = time.monotonic()
        polls = 0
        while time.monotonic() - start < limit:
            present = False
            for role in roles:
                peer = self.peers[role]
                while (sample := peer.subscriber.receive()) is not None:
                    header, _ = self._take(sample)
                    if header.command == ABORT:
                        peer.departed = True
                present |= not peer.departed and self._publishers(peer) > 0
            if not present:
                return
            polls += 1
            if polls % 10 == 0:
                try:
                    self.node.try_cleanup_dead_nodes()
                except Exception:
                    pass
            time.sleep(0.005)

    def abort(self, status, text):
        header = self.header(ABORT)
        header.status = status
        header.set_text(text)
        try:
            self.send(header)
        except Exception as e:
            log(f"could not send Abort: {e}")
        self.linger([COUPLER, FLUID])


# --------------------------------------------------------------------------------------------
# Scene

def load_scene(path):
    """The scene; scripts/run passes the resolved one, so nothing needs to be overridden."""
    with open(path, "rb") as f:
        return tomllib.load(f)


# --------------------------------------------------------------------------------------------
# The structural model

def hermite(xi, le):
    """Cubic Hermite shape functions on [0, le] at ξ = x/le: values, d/dx, d²/dx²."""
    n = np.array([1 - 3 * xi**2 + 2 * xi**3, le * (xi - 2 * xi**2 + xi**3),
                  3 * xi**2 - 2 * xi**3, le * (-xi**2 + xi**3)])
    d1 = np.array([(-6 * xi + 6 * xi**2) / le, 1 - 4 * xi + 3 * xi**2,
                   (6 * xi - 6 * xi**2) / le, -2 * xi + 3 * xi**2])
    d2 = np.array([(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le,
                   (6 - 12 * xi) / le**2, (-2 + 6 * xi) / le])
    return n, d1, d2


class EulerBernoulliBeam:
    """One straight beam, transverse deflection w(s) along e₂ and rotation θ = w′.

    Degrees of freedom: (w, θ) per node; supported ones are removed. Axial motion is
    neglected: the tangential particle forces enter only through their moment about the
    neutral axis, −r (f·t), the adjoint of the velocity map v = ẇ e₂ − r θ̇ t.
    """

    def __init__(self, scene, elements=None):
        info = scene["scene"]
        if int(info.get("dimension", 2)) != 2:
            raise ValueError("the Python beam is 2D only (scene.dimension = 2)")
        structure = scene["structure"]
        beams = structure["beams"]
        if len(beams) != 1:
            raise ValueError(f"the Python beam models one beam, the scene has {len(beams)}")
        beam = beams[0]
        self.spacing = d = float(info["spacing"])
        gravity = np.array(info.get("gravity", [0.0, 0.0]), dtype=float)
        start, end = np.array(beam["start"], float), np.array(beam["end"], float)
        self.length = L = float(np.linalg.norm(end - start))
        self.start = start
        self.t = (end - start) / L
        self.e2 = np.array([-self.t[1], self.t[0]])
        self.height = h = float(beam["height"])
        width = float(beam.get("width") or 1.0)
        material = structure["material"]
        E, nu, rho = float(material["young"]), float(material["poisson"]), float(material["density"])
        second_moment = width * h**3 / 12.0
        if structure.get("plate", False):
            second_moment /= 1.0 - nu**2
        self.EI = E * second_moment
        self.mass_per_length = rho * width * h

        self.elements = int(elements or beam["elements"])
        ne, le = self.elements, L / self.elements
        self.le = le
        ndof = 2 * (ne + 1)
        K = np.zeros((ndof, ndof))
        M = np.zeros((ndof, ndof))
        ke = self.EI / le**3 * np.array([
            [12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
            [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
        me = self.mass_per_length * le / 420.0 * np.array([
            [156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
            [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
        for e in range(ne):
            idx = slice(2 * e, 2 * e + 4)
            K[idx, idx] += ke
            M[idx, idx] += me

        # Loads applied in every step: self weight, distributed load, nodal loads (transverse).
        q = 0.0
        if structure.get("self_weight", True):
            q += self.mass_per_length * float(gravity @ self.e2)
        if beam.get("distributed_load") is not None:
            q += float(np.array(beam["distributed_load"], float) @ self.e2)
        self.applied = self._uniform_load(q)
        for load in beam.get("nodal_loads", []):
            node = self._node_at(float(load["position"]))
            if load.get("force") is not None:
                self.applied[2 * node] += float(np.array(load["force"], float) @ self.e2)
            if load.get("moment") is not None:
                self.applied[2 * node + 1] += float(load["moment"][0])
        self.analytic = self._uniform_load(
            float(np.array(beam["analytic_load"], float) @ self.e2)
            if beam.get("analytic_load") is not None else 0.0)

        fixed = set()
        for node, support in ((0, beam.get("start_support", "free")),
                              (ne, beam.get("end_support", "free"))):
            if support in ("clamped", "pinned"):
                fixed.add(2 * node)
            if support == "clamped":
                fixed.add(2 * node + 1)
        self.free = np.array([i for i in range(ndof) if i not in fixed])
        self.ndof = ndof
        self.K = K[np.ix_(self.free, self.free)]
        self.M = M[np.ix_(self.free, self.free)]

        # Fictitious particles: exactly structure-solver's lattice, order and flags.
        along, across = self._cells(L, d, "end"), self._cells(h, d, "height")
        free_side = beam.get("free_side", "none")
        lowest_is_first = self.e2[1] > 0.0
        if free_side != "none" and abs(self.e2[1]) < 1e-9:
            raise ValueError("structure.beams.0.free_side: below/above needs a section "
                             "direction with a vertical (y) component")
        free_layer = {"none": None,
                      "below": 0 if lowest_is_first else across - 1,
                      "above": across - 1 if lowest_is_first else 0}[free_side]
        s_list, r_list, flags = [], [], []
        for i in range(along):
            s = (i + 0.5) * d
            for j in range(across):
                s_list.append(s)
                r_list.append(-0.5 * h + (j + 0.5) * d)
                flags.append(FLAG_FREE_SIDE if j == free_layer else 0)
        self.s = np.array(s_list)
        self.r = np.array(r_list)
        self.flags = np.array(flags, dtype=float)
        self.count = len(s_list)
        self.reference = (start[None, :] + self.s[:, None] * self.t[None, :]
                          + self.r[:, None] * self.e2[None, :])
        self.reference_volume = d * d
        # Interpolation matrices particle ← free DOFs: w, θ = w′, κ = w″.
        self.W, self.T, self.C = (self._interpolation(self.s)[k][:, self.free] for k in range(3))

        # Probes: named nodal-line quantities (interpolated; at a node they are nodal values).
        self.probes = []
        for probe in structure.get("probes", []):
            if int(probe.get("beam", 0)) != 0:
                raise ValueError(f"probe {probe['name']}: only beam 0 exists")
            rows = self._interpolation(np.array([float(probe["position"]) * L]))
            w_row, th_row = rows[0][0, self.free], rows[1][0, self.free]
            component = probe["component"]
            row = {"displacement_x": w_row * self.e2[0], "displacement_y": w_row * self.e2[1],
                   "rotation_z": th_row}.get(component)
            if row is None:
                raise ValueError(f"probe {probe['name']}: component {component} is not "
                                 "available in 2D")
            self.probes.append((probe["name"], row))

        # Time integrator.
        self.alpha = float(structure.get("alpha", 0.0))
        self.hht = structure.get("integrator", "newmark") == "hht"
        self.beta = (1.0 - self.alpha) ** 2 / 4.0
        self.gamma = 0.5 - self.alpha
        self.dt = None
        # Accepted state at rest, undeformed, a⁰ from the applied loads (as structure-solver).
        nf = len(self.free)
        self.u, self.v = np.zeros(nf), np.zeros(nf)
        self.load = self.applied[self.free].copy()
        self.a = np.linalg.solve(self.M, self.load)
        self.step = 0
        self.time = 0.0
        self.trial = None  # (step, u, v, a, load)

    @staticmethod
    def _cells(extent, spacing, key):
        ratio = extent / spacing
        count = round(ratio)
        if count < 1 or abs(ratio - count) > 1e-9 * max(ratio, 1.0):
            raise ValueError(f"structure.beams.0.{key}: {extent} m is not a whole multiple of "
                             f"the particle spacing {spacing} m")
        return count

    def _node_at(self, position):
        node = position * self.elements
        if abs(node - round(node)) > 1e-9 * max(self.elements, 1):
            raise ValueError(f"nodal load at {position}: not at a node of {self.elements} elements")
        return int(round(node))

    def _uniform_load(self, q):
        f = np.zeros(2 * (self.elements + 1))
        le = self.le
        fe = q * np.array([le / 2, le**2 / 12, le / 2, -le**2 / 12])
        for e in range(self.elements):
            f[2 * e:2 * e + 4] += fe
        return f

    def _interpolation(self, s):
        rows = [np.zeros((len(s), 2 * (self.elements + 1))) for _ in range(3)]
        for p, sp in enumerate(s):
            e = min(int(math.floor(sp / self.le)), self.elements - 1)
            n, d1, d2 = hermite((sp - e * self.le) / self.le, self.le)
            for k, values in enumerate((n, d1, d2)):
                rows[k][p, 2 * e:2 * e + 4] = values
        return rows

    # -- the participant's operations -------------------------------------------------------
    def declaration(self):
        positions = self.reference.ravel()
        volumes = np.full(self.count, self.reference_volume)
        return np.concatenate([positions, volumes, self.flags])

    def nodal_loads(self, forces):
        f = forces.reshape(self.count, 2)
        normal, tangential = f @ self.e2, f @ self.t
        return self.applied[self.free] + self.W.T @ normal + self.T.T @ (-self.r * tangential)

    def _factor(self, dt):
        if self.dt != dt:
            stiffness = (1.0 + self.alpha) * self.K if self.hht else self.K
            self.effective_inverse = np.linalg.inv(stiffness + self.M / (self.beta * dt * dt))
            self.dt = dt

    def iterate(self, step, t, dt, forces):
        """One step from the accepted state under the particle forces; returns ũ (N·2)."""
        if step != self.step + 1:
            raise ValueError(f"asked for step {step} but the accepted state is step {self.step}")
        self._factor(dt)
        load = self.nodal_loads(forces)
        b, g = self.beta, self.gamma
        u, v, a = self.u, self.v, self.a
        inertia = self.M @ (u / (b * dt * dt) + v / (b * dt) + (0.5 / b - 1.0) * a)
        if self.hht:
            rhs = (1.0 + self.alpha) * load - self.alpha * self.load + self.alpha * (self.K @ u) \
                + inertia
        else:
            rhs = load + inertia
        u1 = self.effective_inverse @ rhs
        a1 = (u1 - u) / (b * dt * dt) - v / (b * dt) - (0.5 / b - 1.0) * a
        v1 = v + dt * ((1.0 - g) * a + g * a1)
        self.trial = (step, t, u1, v1, a1, load)
        w_dot, th_dot = self.W @ v1, self.T @ v1
        velocities = w_dot[:, None] * self.e2[None, :] - (self.r * th_dot)[:, None] * self.t[None, :]
        return velocities.ravel()

    def accept(self, step):
        """Commits the trial of `step`; returns positions (N·2) and volumes (N)."""
        if self.trial is None or self.trial[0] != step:
            raise ValueError(f"accept of step {step} without a structure solve of that step")
        self.step, self.time, self.u, self.v, self.a, self.load = self.trial
        self.trial = None
        w, th, kappa = self.W @ self.u, self.T @ self.u, self.C @ self.u
        offset = (w[:, None] * self.e2[None, :]
                  + self.r[:, None] * ((np.cos(th) - 1.0)[:, None] * self.e2[None, :]
                                       - np.sin(th)[:, None] * self.t[None, :]))
        positions = (self.reference + offset).ravel()
        volumes = self.reference_volume * (np.cos(th) + th * np.sin(th) - self.r * kappa)
        return positions, volumes

    def probe_values(self, u=None):
        u = self.u if u is None else u
        return [(name, float(row @ u)) for name, row in self.probes]

    def static(self, analytic=True):
        load = self.applied + (self.analytic if analytic else 0.0)
        return np.linalg.solve(self.K, load[self.free])


# --------------------------------------------------------------------------------------------
# Outputs

class Outputs:
    def __init__(self, directory, beam, scene_name):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.beam = beam
        self.scene_name = scene_name
        self.solves = 0
        self.probes = open(self.directory / "probes.csv", "w", buffering=1)
        self.probes.write(",".join(["time"] + [name for name, _ in beam.probes]) + "\n")

    def row(self):
        values = [f"{self.beam.time:.9e}"] + [f"{v:.9e}" for _, v in self.beam.probe_values()]
        self.probes.write(",".join(values) + "\n")

    def finish(self):
        self.probes.flush()
        self.probes.close()
        b = self.beam
        summary = {
            "scene": self.scene_name, "model": "euler-bernoulli (cubic Hermite, Python)",
            "dimension": 2, "elements": b.elements, "degrees_of_freedom": int(len(b.free)),
            "fictitious_particles": b.count, "steps": b.step, "time": b.time,
            "structure_solves": self.solves, "bending_stiffness": b.EI,
        }
        for name, value in b.probe_values(b.static(True)):
            summary[f"static_{name}"] = value
        for name, value in b.probe_values(b.static(False)):
            summary[f"static_applied_{name}"] = value
        for name, value in b.probe_values():
            summary[f"final_{name}"] = value
        (self.directory / "structure-summary.json").write_text(json.dumps(summary, indent=2) + "\n")


# --------------------------------------------------------------------------------------------
# The message loop (PROTOCOL.md §4)

def check_finite(values, what, header, sender):
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise Failure(NON_FINITE, (
            f"non-finite {what} from the {sender} solver at step {header.step}, iteration "
            f"{header.iteration} (value index {int(bad[0])})"))


def structure_loop(endpoint, beam, outputs):
    n, dim = beam.count, 2
    header = endpoint.header(INITIALIZE)
    header.dimension, header.count = dim, n
    endpoint.send(header, beam.declaration())
    steps = iterations = 0

    def wanted(role, h):
        return (role == FLUID and h.command == ITERATE) or \
               (role == COUPLER and h.command in (ACCEPT_STEP, FINISH))

    while True:
        role, h, payload = endpoint.receive(FLUID, wanted)
        started = time.perf_counter()
        if h.protocol_version != PROTOCOL_VERSION:
            raise Failure(VERSION_MISMATCH, (
                f"{ROLE_NAME[role]} speaks protocol version {h.protocol_version}, "
                f"this process version {PROTOCOL_VERSION}"))
        if h.command == ITERATE:
            if payload.size != n * dim:
                raise Failure(PROTOCOL_ERROR,
                              f"forces: payload has {payload.size} values, expected {n * dim}")
            check_finite(payload, "forces", h, "fluid")
            try:
                velocities = beam.iterate(h.step, h.time, h.dt, payload)
            except ValueError as e:
                raise Failure(SOLVER_ERROR, f"structure solver failed at step {h.step}, "
                                            f"iteration {h.iteration}: {e}")
            check_finite(velocities, "velocities", h, "structure")
            reply = endpoint.reply_header(ITERATE, h)
            reply.compute_seconds = time.perf_counter() - started
            endpoint.send(reply, velocities)
            iterations += 1
            outputs.solves += 1
        elif h.command == ACCEPT_STEP:
            try:
                positions, volumes = beam.accept(h.step)
            except ValueError as e:
                raise Failure(SOLVER_ERROR, f"structure solver failed at step {h.step}, "
                                            f"iteration {h.iteration}: {e}")
            geometry = np.concatenate([positions, volumes])
            check_finite(geometry, "geometry", h, "structure")
            outputs.row()
            reply = endpoint.reply_header(ACCEPT_STEP, h)
            reply.compute_seconds = time.perf_counter() - started
            endpoint.send(reply, geometry)
            steps += 1
        else:  # Finish
            outputs.finish()
            endpoint.mark_departed(COUPLER)
            endpoint.mark_departed(FLUID)
            endpoint.send(endpoint.reply_header(FINISH, h))
            endpoint.linger([COUPLER])
            return steps, iterations


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=os.environ.get("FSI_SCENE"), help="scene file (FSI_SCENE)")
    p.add_argument("--run-id", default=os.environ.get("FSI_RUN_ID"), help="run id (FSI_RUN_ID)")
    p.add_argument("--out", default=os.environ.get("FSI_OUT"), help="output directory (FSI_OUT)")
    p.add_argument("--elements", type=int, help="number of Hermite elements (default: the scene's)")
    p.add_argument("--static", action="store_true",
                   help="print the static answer (applied + analytic load) as JSON and exit")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    iox2.set_log_level(iox2.LogLevel.Error)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _on_signal)
    if not args.scene:
        log("error: no scene (give --scene FILE or set FSI_SCENE)")
        return 2
    setup_error = None
    beam = None
    try:
        scene = load_scene(args.scene)
        beam = EulerBernoulliBeam(scene, args.elements)
    except (OSError, KeyError, ValueError, TypeError, tomllib.TOMLDecodeError) as e:
        setup_error = f"structure model: {type(e).__name__}: {e}"
    if args.static:
        if setup_error:
            log(f"error: {setup_error}")
            return 1
        print(json.dumps({"static": dict(beam.probe_values(beam.static(True)))}, indent=2))
        return 0
    if not args.run_id:
        log("error: a coupled run needs --run-id ID (or FSI_RUN_ID)")
        return 2
    coupling = scene.get("coupling", {}) if setup_error is None else {}
    timeouts = coupling.get("timeouts", {})
    startup, reply = float(timeouts.get("startup", 60.0)), float(timeouts.get("reply", 600.0))

    try:
        endpoint = Endpoint(args.run_id, startup, reply)
    except (Failure, PeerAborted) as e:
        log(f"error: {e}")
        return 1
    except Exception as e:
        log(f"error: cannot set up the iceoryx2 transport: {e!r}")
        return 1
    code = 1
    try:
        if setup_error:
            raise Failure(SOLVER_ERROR, setup_error)
        log(f"Euler–Bernoulli beam: {beam.elements} Hermite elements, D = {beam.EI:.6g} N·m, "
            f"{beam.count} fictitious particles, run {args.run_id}")
        out = args.out or scene.get("output", {}).get("directory") \
            or os.path.join("out", scene["scene"].get("name", "run"))
        outputs = Outputs(out, beam, scene["scene"].get("name", ""))
        steps, iterations = structure_loop(endpoint, beam, outputs)
        log(f"coupled run complete: {steps} steps, {iterations} structure solves")
        code = 0
    except PeerAborted as e:
        log(f"error: {e}")
    except Failure as e:
        log(f"error: {e}")
        endpoint.abort(e.status, str(e))
    except Exception as e:
        text = f"structure solver failed: {type(e).__name__}: {e}"
        log(f"error: {text}")
        endpoint.abort(SOLVER_ERROR, text)
    finally:
        endpoint.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
