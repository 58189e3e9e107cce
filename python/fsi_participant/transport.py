"""Waiting, sending and failure detection over iceoryx2 (PROTOCOL.md §2).

One `Endpoint` per process: its node, its own publisher and wake listener, and a subscriber
and a notifier for each of its two peers. Every wait is a timed wait of at most 100 ms, so
that a lost peer, a hung peer and a signal are all noticed while waiting.
"""

import ctypes
import re
import signal
import time
from collections import deque

import numpy as np

import iceoryx2 as iox2

from .wire import (
    HEADER_BYTES, INITIAL_SLICE_LEN, MAX_LISTENERS, MAX_NODES, MAX_NOTIFIERS, MAX_PUBLISHERS,
    MAX_SUBSCRIBERS, PROTOCOL_VERSION, SUBSCRIBER_BORROWED, SUBSCRIBER_BUFFER, Command,
    FsiHeader, Role, Status, readers, status_name,
)

POLL = 0.1           # s: longest timed wait
CLEANUP_EVERY = 3    # polls: dead-node cleanup and publisher check every 300 ms
LINGER = 2.0         # s: longest stay after a last message
STASH_LIMIT = SUBSCRIBER_BORROWED - 2
RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


class Failure(Exception):
    """Stops the run: an Abort with `status` and this text goes to both peers."""

    def __init__(self, status, text):
        super().__init__(text)
        self.status = Status(status)


class PeerAborted(Exception):
    """A peer sent Abort: stop with a non-zero exit status and do not answer it."""

    def __init__(self, by, status, text):
        super().__init__(f"run aborted by `{by.label}` ({status_name(status)}): {text}")
        self.by, self.status = by, status


# Messages a role never reads and drops on arrival (PROTOCOL.md §3); Abort is always read.
READS = {
    Role.STRUCTURE: {Role.COUPLER: {Command.ACCEPT_STEP, Command.FINISH},
                     Role.FLUID: {Command.ITERATE}},
    Role.FLUID: {Role.COUPLER: {Command.ITERATE, Command.ACCEPT_STEP, Command.FINISH},
                 Role.STRUCTURE: {Command.INITIALIZE, Command.ACCEPT_STEP}},
    Role.COUPLER: {Role.FLUID: set(Command), Role.STRUCTURE: set(Command)},
}

_signalled = []


def install_signal_handlers():
    """SIGINT and SIGTERM set a flag that every timed wait checks (PROTOCOL.md §2)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, _frame: _signalled.append(signum))


def check_signal():
    if _signalled:
        raise Failure(Status.INTERRUPTED,
                      f"interrupted by signal {signal.Signals(_signalled[0]).name}")


class Message:
    """A received message, copied out of shared memory: `header` and `payload` (float64)."""

    __slots__ = ("sender", "header", "payload")

    def __init__(self, sender, header, payload):
        self.sender, self.header, self.payload = sender, header, payload

    @property
    def command(self):
        return self.header.command


class _Peer:
    def __init__(self, role):
        self.role = role
        self.data = self.subscriber = self.wake = self.notifier = None
        self.departed = False  # said Finish or Abort: its leaving is expected
        self.stash = deque()   # messages that arrived before they were wanted


class Endpoint:
    """The process's connection to a run as `role`; waits for both peers on creation."""

    def __init__(self, role, run_id, startup_timeout=60.0, reply_timeout=600.0,
                 protocol_version=PROTOCOL_VERSION):
        if not RUN_ID.fullmatch(run_id or ""):
            raise Failure(Status.PROTOCOL_ERROR,
                          f"run id `{run_id}` must be 1-64 characters of A-Z, a-z, 0-9, '-', '_'")
        self.role = Role(role)
        self.run_id = run_id
        self.reply_timeout = float(reply_timeout)
        self.protocol_version = protocol_version
        self.ports = []
        self.node = None
        self.peers = {}
        # The start-up timeout counts from here, as in the Rust transport (PROTOCOL.md §2):
        # opening services whose creator was killed can itself take seconds.
        started = time.monotonic()
        try:
            self._create()
        except Exception:
            self.close()
            raise
        try:
            self._wait_for_peers(float(startup_timeout), started)
        except Failure as e:
            # The peers that did come learn why the run does not start.
            self.abort(e.status, str(e))
            self.close()
            raise
        except BaseException:
            self.close()
            raise

    # -- set-up and leaving -------------------------------------------------------------------
    def _name(self, role, kind):
        return iox2.ServiceName.new(f"fsi/{self.run_id}/{role.label}/{kind}")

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
        # Signals are Python's (a flag checked after every timed wait), not iceoryx2's.
        self.node = (iox2.NodeBuilder.new()
                     .name(iox2.NodeName.new(f"fsi-{self.run_id}-{self.role.label}"))
                     .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                     .create(iox2.ServiceType.Ipc))
        self.own_data = self._open_data(self.role)
        self.publisher = (self.own_data.publisher_builder()
                          .initial_max_slice_len(INITIAL_SLICE_LEN)
                          .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                          .create())
        self.ports.append(self.publisher)
        self.own_wake = self._open_wake(self.role)
        self.listener = self.own_wake.listener_builder().create()
        self.ports.append(self.listener)
        for role in Role:
            if role == self.role:
                continue
            peer = _Peer(role)
            peer.data = self._open_data(role)
            peer.subscriber = peer.data.subscriber_builder().buffer_size(SUBSCRIBER_BUFFER).create()
            self.ports.append(peer.subscriber)
            peer.wake = self._open_wake(role)
            peer.notifier = peer.wake.notifier_builder().create()
            self.ports.append(peer.notifier)
            self.peers[role] = peer

    def close(self):
        """Ports first, then the services and the node: nothing of this process stays."""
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

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

    # -- liveness -----------------------------------------------------------------------------
    def _publishers(self, peer):
        return peer.data.dynamic_config.number_of_publishers

    def _lost(self):
        """A peer whose process is gone; the cleanup also removes its stale shared memory."""
        try:
            self.node.try_cleanup_dead_nodes()
        except Exception:
            pass
        for peer in self.peers.values():
            if not peer.departed and self._publishers(peer) == 0:
                return Failure(Status.PEER_LOST,
                               f"lost participant `{peer.role.label}`: its process is gone")
        return None

    def _wait_for_peers(self, timeout, start):
        seen = set()
        while True:
            missing = [p.role for p in self.peers.values() if self._publishers(p) < 1]
            seen.update(r for r in self.peers if r not in missing)
            if not missing and self.own_data.dynamic_config.number_of_subscribers >= 2:
                return
            self._drain(lambda _m: False)
            gone = [r for r in missing if r in seen]
            if gone:
                raise Failure(Status.PEER_LOST,
                              f"lost participant `{gone[0].label}`: its process is gone")
            if time.monotonic() - start > timeout:
                names = ", ".join(r.label for r in (missing or self.peers))
                raise Failure(Status.PEER_LOST,
                              f"participant(s) {names} did not connect within {timeout:g} s")
            check_signal()
            time.sleep(0.005)

    # -- receiving ----------------------------------------------------------------------------
    @staticmethod
    def _take(role, sample):
        """Copies header and payload out of shared memory and releases the sample.

        iceoryx2 0.10.0's Python binding reports the slice length in bytes (upstream issue
        #1533): the element count comes from the sample header instead.
        """
        header = FsiHeader.from_buffer_copy(
            (ctypes.c_char * HEADER_BYTES).from_address(sample.user_header_ptr))
        n = sample.header.number_of_elements
        if n:
            view = np.ctypeslib.as_array((ctypes.c_double * n).from_address(sample.payload_ptr))
            payload = np.array(view, dtype=np.float64)  # a copy: the sample is released next
        else:
            payload = np.zeros(0)
        sample.delete()
        return Message(role, header, payload)

    def _keep(self, peer, message):
        if message.command not in READS[self.role][peer.role]:
            return
        if len(peer.stash) >= STASH_LIMIT:
            raise Failure(Status.PROTOCOL_ERROR, (
                f"more than {STASH_LIMIT} unexpected messages from {peer.role.label} "
                f"(last: {message.header.describe()})"))
        peer.stash.append(message)

    def _drain(self, accept):
        """Reads everything that has arrived; returns the first message `accept` selects."""
        for peer in self.peers.values():
            while (sample := peer.subscriber.receive()) is not None:
                message = self._take(peer.role, sample)
                if message.command == Command.ABORT:
                    peer.departed = True
                    raise PeerAborted(peer.role, message.header.status, message.header.text())
                if message.command == Command.FINISH:
                    peer.departed = True
                if accept(message):
                    return message
                self._keep(peer, message)
        return None

    def receive(self, expected, accept, timeout=None):
        """The next message that `accept(message)` selects, from the stash or the wire.

        `expected` names the peer whose silence past `timeout` (default: the reply timeout)
        makes it hung. A lost peer is reported after one more pass, so that its last messages
        are still read.
        """
        timeout = self.reply_timeout if timeout is None else timeout
        for peer in self.peers.values():
            for i, message in enumerate(peer.stash):
                if accept(message):
                    del peer.stash[i]
                    return message
        start = time.monotonic()
        polls = 0
        lost = None
        while True:
            message = self._drain(accept)
            if message is not None:
                return message
            if lost is not None:
                raise lost
            try:
                self.listener.timed_wait(iox2.Duration.from_secs_f64(POLL))
            except iox2.ListenerWaitError:
                pass  # InterruptSignal: a signal arrived during the wait; the flag says which
            check_signal()
            polls += 1
            if polls % CLEANUP_EVERY == 0:
                lost = self._lost()
            if time.monotonic() - start > timeout:
                raise Failure(Status.PEER_LOST, f"participant `{Role(expected).label}` did not "
                                                f"answer within {timeout:g} s")

    # -- sending ------------------------------------------------------------------------------
    def header(self, command, to=None):
        """A header from this process; a reply copies step, iteration, time, dt, dimension
        and count from the message `to` it answers."""
        h = FsiHeader()
        h.protocol_version = self.protocol_version
        h.sender = self.role
        h.command = command
        if to is not None:
            for field in ("dimension", "count", "step", "iteration", "time", "dt"):
                setattr(h, field, getattr(to, field))
        return h

    def send(self, header, payload=None):
        """Loans a slice, writes the payload into it, sets the header, sends, wakes its readers."""
        data = np.zeros(0) if payload is None else np.ascontiguousarray(payload, np.float64).ravel()
        sample = self.publisher.loan_slice_uninit(int(data.size))
        if data.size:
            view = np.ctypeslib.as_array(
                (ctypes.c_double * data.size).from_address(sample.payload_ptr))
            view[:] = data
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), HEADER_BYTES)
        sample.assume_init().send()
        woken = readers(header.sender, header.command)
        for role, peer in self.peers.items():
            if role not in woken:
                continue  # it drops this message: waking it would only take a core
            try:
                peer.notifier.notify()
            except Exception:
                pass  # a peer that is gone is found by the liveness check

    def mark_departed(self, *roles):
        for role in roles:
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
                    if self._take(role, sample).command == Command.ABORT:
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
        """Tells both peers why this process stops, then stays until they have read it."""
        header = self.header(Command.ABORT)
        header.status = status
        header.set_text(text)
        try:
            self.send(header)
        except Exception:
            pass  # the peers find a vanished process by their liveness check
        self.linger(list(self.peers))
