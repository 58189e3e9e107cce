//! The contract between the coupler and the two solvers of the SPH–FEM co-simulation
//! (`PROTOCOL.md` at the repository root describes it for other languages).
//!
//! * [`scene`]: the scene-file schema, parsed once for every process.
//! * [`wire`]: service names, the message header, commands and status codes.
//! * [`transport`]: the iceoryx2 endpoint of one process, with dead-peer detection.
//! * [`participant`]: the API a solver calls ([`Participant`]) and the loops that run a
//!   [`FluidHandler`] or a [`StructureHandler`] ([`drive_fluid`], [`drive_structure`]).
//! * [`driver`]: the coupler's side ([`CouplerLink`]) and the shared checks.
//! * [`cli`]: options and logging shared by the executables.
//! * [`checkpoint`]: the checkpoint files of a run and the cutting back of its CSV outputs.
//!
//! Units are SI throughout (m, kg, s, N, Pa). In 2D, extensive quantities (forces,
//! volumes, masses) are per unit depth of 1 m.

pub mod checkpoint;
pub mod cli;
pub mod driver;
pub mod handler;
pub mod participant;
pub mod scene;
pub mod summary;
pub mod transport;
pub mod wire;

pub use driver::{ConnectOptions, CouplerLink, DriverError, ExchangeTimes, ParticipantStats};
pub use handler::{
    FLAG_FREE_SIDE, FluidHandler, Geometry, HandlerError, StepInfo, StructureHandler,
};
pub use participant::{Action, Participant, drive_fluid, drive_structure};
pub use transport::{Endpoint, Received, Timeouts, TransportError};
pub use wire::{Command, Header, PROTOCOL_VERSION, Role, ServiceNames, Status};
