//! The contract between the coupler and the two solvers of the SPH–FEM co-simulation.
//!
//! * [`scene`]: the scene-file schema, parsed once for every process.
//!
//! Units are SI throughout (m, kg, s, N, Pa). In 2D, extensive quantities (forces,
//! volumes, masses) are per unit depth of 1 m.

pub mod handler;
pub mod scene;

pub use handler::{
    FLAG_FREE_SIDE, FluidHandler, Geometry, HandlerError, StepInfo, StructureHandler,
};
pub mod transport;
pub mod wire;

pub use transport::{Endpoint, Received, Timeouts, TransportError};
pub use wire::{Command, Header, PROTOCOL_VERSION, Role, ServiceNames, Status};
pub mod driver;

pub use driver::{
    ConnectOptions, CouplerLink, DriverError, ExchangeTimes, ParticipantStats, drive_fluid,
    drive_structure,
};
pub mod cli;
