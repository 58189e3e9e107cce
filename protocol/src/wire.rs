//! What travels between the processes: service names, the message header, commands,
//! status codes and buffer layouts. `PROTOCOL.md` at the repository root describes the same
//! contract for implementers in other languages; keep the two in step.

use iceoryx2::prelude::*;

/// Version of this contract. A participant that speaks another version is refused at the
/// handshake.
pub const PROTOCOL_VERSION: u32 = 1;

/// Capacity of the UTF-8 text field of [`Header`] (NUL-padded).
pub const MESSAGE_BYTES: usize = 256;

/// The three processes of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Role {
    Coupler = 1,
    Fluid = 2,
    Structure = 3,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Coupler, Role::Fluid, Role::Structure];

    /// Lower-case name used in service names and messages.
    pub fn name(self) -> &'static str {
        match self {
            Role::Coupler => "coupler",
            Role::Fluid => "fluid",
            Role::Structure => "structure",
        }
    }

    pub fn from_u32(value: u32) -> Option<Role> {
        Role::ALL.into_iter().find(|r| *r as u32 == value)
    }

    /// The two other roles.
    pub fn peers(self) -> [Role; 2] {
        match self {
            Role::Coupler => [Role::Fluid, Role::Structure],
            Role::Fluid => [Role::Coupler, Role::Structure],
            Role::Structure => [Role::Coupler, Role::Fluid],
        }
    }
}

/// What a message belongs to. Its payload depends on the sender and the command (see the
/// table in `PROTOCOL.md` and [`Message`](crate::Message)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// Handshake: structure declares its fictitious particles, fluid acknowledges.
    Initialize = 1,
    /// One coupling iteration.
    Iterate = 2,
    /// Accept the last iteration as the state at the end of the step.
    AcceptStep = 3,
    /// Normal end of the run.
    Finish = 4,
    /// The run stops because of an error; `status` and the text say why.
    Abort = 5,
}

impl Command {
    /// The roles that read this command when `sender` sends it (PROTOCOL.md §3); the others
    /// receive the sample too but drop it. Used to wake only the readers.
    pub fn readers(self, sender: Role) -> &'static [Role] {
        use Role::{Coupler, Fluid, Structure};
        match (sender, self) {
            (Coupler, Command::Iterate) => &[Fluid],
            (Fluid, Command::Initialize) | (Fluid, Command::AcceptStep) => &[Coupler],
            (Structure, Command::Iterate) => &[Coupler],
            (Fluid, Command::Iterate) => &[Structure, Coupler],
            (Structure, Command::Initialize) | (Structure, Command::AcceptStep) => {
                &[Fluid, Coupler]
            }
            (Fluid, Command::Finish) | (Structure, Command::Finish) => &[Coupler],
            (Coupler, _) => &[Fluid, Structure],
            (Fluid, _) => &[Coupler, Structure],
            (Structure, _) => &[Coupler, Fluid],
        }
    }

    pub fn from_u32(value: u32) -> Option<Command> {
        [
            Command::Initialize,
            Command::Iterate,
            Command::AcceptStep,
            Command::Finish,
            Command::Abort,
        ]
        .into_iter()
        .find(|c| *c as u32 == value)
    }
}

/// Status codes carried in [`Header::status`]; 0 is success.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Status {
    Ok = 0,
    VersionMismatch = 1,
    DimensionMismatch = 2,
    CountMismatch = 3,
    /// A buffer held NaN or infinity.
    NonFinite = 4,
    /// The coupling iteration did not converge within its limit.
    NotConverged = 5,
    /// The interface velocity exceeded the scene's divergence limit.
    Diverged = 6,
    /// A participant disappeared or stopped answering.
    PeerLost = 7,
    /// A solver reported an error (its text says which).
    SolverError = 8,
    /// Malformed message (wrong payload length, unknown command, …).
    ProtocolError = 9,
    /// Stopped by a signal (SIGINT / SIGTERM).
    Interrupted = 10,
}

impl Status {
    pub fn from_u32(value: u32) -> Status {
        use Status::*;
        [
            Ok,
            VersionMismatch,
            DimensionMismatch,
            CountMismatch,
            NonFinite,
            NotConverged,
            Diverged,
            PeerLost,
            SolverError,
            ProtocolError,
            Interrupted,
        ]
        .into_iter()
        .find(|c| *c as u32 == value)
        .unwrap_or(ProtocolError)
    }
}

/// The user header of every message. `#[repr(C)]`, 328 bytes, no implicit padding.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FsiHeader")]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`Role`] of the sender.
    pub sender: u32,
    /// [`Command`] this message belongs to.
    pub command: u32,
    /// [`Status`]; 0 = success.
    pub status: u32,
    /// Spatial dimension of the buffers (2 or 3).
    pub dimension: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// Number of fictitious particles the payload describes.
    pub count: u64,
    /// Time step index n + 1 (the first step is 1; 0 during the handshake).
    pub step: u64,
    /// Coupling iteration within the step, from 0.
    pub iteration: u64,
    /// Time at the end of the step t^{n+1} (s).
    pub time: f64,
    /// Time step Δt (s).
    pub dt: f64,
    /// Wall-clock seconds the sender spent computing this message (0 for the coupler).
    pub compute_seconds: f64,
    /// UTF-8 text, NUL-padded: the reason of an Abort or a refusal, else empty.
    pub message: [u8; MESSAGE_BYTES],
}

impl Default for Header {
    fn default() -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            sender: 0,
            command: 0,
            status: 0,
            dimension: 0,
            reserved: 0,
            count: 0,
            step: 0,
            iteration: 0,
            time: 0.0,
            dt: 0.0,
            compute_seconds: 0.0,
            message: [0; MESSAGE_BYTES],
        }
    }
}

impl Header {
    /// The text field as a string (up to the first NUL).
    pub fn text(&self) -> String {
        let end = self
            .message
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(MESSAGE_BYTES);
        String::from_utf8_lossy(&self.message[..end]).into_owned()
    }

    /// Sets the text field, truncated at a character boundary to fit.
    pub fn set_text(&mut self, text: &str) {
        self.message = [0; MESSAGE_BYTES];
        let mut end = text.len().min(MESSAGE_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.message[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    pub fn command(&self) -> Option<Command> {
        Command::from_u32(self.command)
    }

    pub fn sender(&self) -> Option<Role> {
        Role::from_u32(self.sender)
    }

    pub fn status(&self) -> Status {
        Status::from_u32(self.status)
    }
}

/// Service names of one run. Every name starts with `fsi/<run id>/` so that concurrent runs
/// never share a service.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    run_id: String,
}

impl ServiceNames {
    /// Run ids are 1–64 characters of `[A-Za-z0-9_-]`.
    pub fn new(run_id: &str) -> Result<Self, String> {
        let ok = !run_id.is_empty()
            && run_id.len() <= 64
            && run_id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if ok {
            Ok(Self {
                run_id: run_id.to_string(),
            })
        } else {
            Err(format!(
                "run id `{run_id}` must be 1-64 characters of A-Z, a-z, 0-9, '-', '_'"
            ))
        }
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// Publish–subscribe data service on which `role` publishes (`fsi/<run>/<role>/data`).
    pub fn data(&self, role: Role) -> String {
        format!("fsi/{}/{}/data", self.run_id, role.name())
    }

    /// Event service on which `role` listens to be woken (`fsi/<run>/<role>/wake`).
    pub fn wake(&self, role: Role) -> String {
        format!("fsi/{}/{}/wake", self.run_id, role.name())
    }

    /// Node name of `role` (`fsi-<run>-<role>`).
    pub fn node(&self, role: Role) -> String {
        format!("fsi-{}-{}", self.run_id, role.name())
    }
}

/// Service settings, identical in every process (iceoryx2 checks them against the creator's).
pub mod settings {
    /// Publishers per data service: its owner.
    pub const MAX_PUBLISHERS: usize = 1;
    /// Subscribers per data service: the two peers, plus room for a monitor.
    pub const MAX_SUBSCRIBERS: usize = 3;
    /// Samples a subscriber may hold unread.
    pub const SUBSCRIBER_BUFFER: usize = 16;
    /// Samples a subscriber may borrow at once.
    pub const SUBSCRIBER_BORROWED: usize = 8;
    /// Nodes per service.
    pub const MAX_NODES: usize = 4;
    /// Notifiers per wake service: the two peers, plus one spare.
    pub const MAX_NOTIFIERS: usize = 3;
    /// Listeners per wake service: its owner.
    pub const MAX_LISTENERS: usize = 1;
    /// Initial slice length of a publisher (f64); the segment grows as needed (power of two).
    pub const INITIAL_SLICE_LEN: usize = 4096;
}

#[cfg(test)]
mod tests {
    use super::{Command, Role};

    /// The "read by" column of PROTOCOL.md §3; Abort and anything unlisted go to both peers.
    #[test]
    fn readers_follow_the_message_table() {
        use Command::*;
        use Role::*;
        let table: &[(Role, Command, &[Role])] = &[
            (Structure, Initialize, &[Fluid, Coupler]),
            (Fluid, Initialize, &[Coupler]),
            (Coupler, Iterate, &[Fluid]),
            (Fluid, Iterate, &[Structure, Coupler]),
            (Structure, Iterate, &[Coupler]),
            (Coupler, AcceptStep, &[Fluid, Structure]),
            (Structure, AcceptStep, &[Fluid, Coupler]),
            (Fluid, AcceptStep, &[Coupler]),
            (Coupler, Finish, &[Fluid, Structure]),
            (Fluid, Finish, &[Coupler]),
            (Structure, Finish, &[Coupler]),
        ];
        for (sender, command, readers) in table {
            let mut got = command.readers(*sender).to_vec();
            let mut want = readers.to_vec();
            got.sort_by_key(|r| *r as u32);
            want.sort_by_key(|r| *r as u32);
            assert_eq!(got, want, "{sender:?} {command:?}");
        }
        for sender in [Coupler, Fluid, Structure] {
            let mut both = sender.peers().to_vec();
            let mut got = Abort.readers(sender).to_vec();
            both.sort_by_key(|r| *r as u32);
            got.sort_by_key(|r| *r as u32);
            assert_eq!(got, both, "Abort from {sender:?}");
        }
    }
}
