//! The message loops that run a [`FluidHandler`] or a [`StructureHandler`] as a participant,
//! and the coupler's side of the exchange ([`CouplerLink`]).
//!
//! Sequence of one step (see `PROTOCOL.md`): coupler → Iterate(u) → fluid → Iterate(f) →
//! structure → Iterate(ũ) → coupler, repeated; then coupler → AcceptStep(u) → structure →
//! AcceptStep(x, V) → fluid → AcceptStep → coupler.

use crate::handler::{Geometry, HandlerError, StepInfo};
use crate::transport::{Endpoint, Received, Timeouts, TransportError};
use crate::wire::{Command, Header, PROTOCOL_VERSION, Role, Status};
use std::fmt;
use std::time::Instant;

/// Why a participant stopped with an error.
#[derive(Debug)]
pub enum DriverError {
    Transport(TransportError),
    /// The handshake was refused (by this process or by a peer).
    Refused {
        status: Status,
        text: String,
    },
    /// The solver failed.
    Solver {
        role: Role,
        step: u64,
        iteration: u64,
        message: String,
    },
    /// A buffer held NaN or infinity.
    NonFinite {
        role: Role,
        what: &'static str,
        step: u64,
        iteration: u64,
        index: usize,
    },
    /// A message broke the contract.
    Protocol(String),
}

impl fmt::Display for DriverError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DriverError::Transport(e) => write!(f, "{e}"),
            DriverError::Refused { status, text } => {
                write!(f, "handshake refused ({status:?}): {text}")
            }
            DriverError::Solver {
                role,
                step,
                iteration,
                message,
            } => {
                write!(
                    f,
                    "{} solver failed at step {step}, iteration {iteration}: {message}",
                    role.name()
                )
            }
            DriverError::NonFinite {
                role,
                what,
                step,
                iteration,
                index,
            } => write!(
                f,
                "non-finite {what} from the {} solver at step {step}, iteration {iteration} (value index {index})",
                role.name()
            ),
            DriverError::Protocol(m) => write!(f, "protocol error: {m}"),
        }
    }
}

impl std::error::Error for DriverError {}

impl From<TransportError> for DriverError {
    fn from(e: TransportError) -> Self {
        DriverError::Transport(e)
    }
}

impl DriverError {
    pub fn status(&self) -> Status {
        match self {
            DriverError::Transport(e) => e.status(),
            DriverError::Refused { status, .. } => *status,
            DriverError::Solver { .. } => Status::SolverError,
            DriverError::NonFinite { .. } => Status::NonFinite,
            DriverError::Protocol(_) => Status::ProtocolError,
        }
    }

    /// True when the error came from a peer's Abort (then it need not be echoed back).
    fn came_from_peer(&self) -> bool {
        matches!(self, DriverError::Transport(TransportError::Aborted { .. }))
    }
}

/// How a participant connects.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    pub run_id: String,
    pub timeouts: Timeouts,
    /// Protocol version to announce; [`PROTOCOL_VERSION`] except in refusal tests.
    pub protocol_version: u32,
}

impl ConnectOptions {
    pub fn new(run_id: impl Into<String>, timeouts: Timeouts) -> Self {
        Self {
            run_id: run_id.into(),
            timeouts,
            protocol_version: PROTOCOL_VERSION,
        }
    }

    /// Options for run `run_id` with the timeouts of the scene's `[coupling]` section (the
    /// defaults when the scene has none).
    pub fn for_scene(run_id: impl Into<String>, scene: &crate::scene::Scene) -> Self {
        let timeouts = scene
            .coupling
            .as_ref()
            .map(|c| Timeouts::from(&c.timeouts))
            .unwrap_or_default();
        Self::new(run_id, timeouts)
    }
}

/// Wall-clock figures of one participant's run.
#[derive(Debug, Clone, Default)]
pub struct ParticipantStats {
    pub iterations: u64,
    pub steps: u64,
    /// Seconds spent inside the handler.
    pub compute_seconds: f64,
    /// Seconds spent waiting for messages.
    pub wait_seconds: f64,
}

impl ParticipantStats {
    /// Logs the figures of a finished coupled run.
    pub fn log(&self) {
        tracing::info!(
            steps = self.steps,
            iterations = self.iterations,
            compute_seconds = self.compute_seconds,
            wait_seconds = self.wait_seconds,
            "coupled run complete"
        );
    }
}

pub(crate) fn first_non_finite(values: &[f64]) -> Option<usize> {
    values.iter().position(|v| !v.is_finite())
}

pub(crate) fn info_of(h: &Header) -> StepInfo {
    StepInfo {
        step: h.step,
        iteration: h.iteration as u32,
        time: h.time,
        dt: h.dt,
    }
}

pub(crate) fn reply_header(endpoint: &Endpoint, command: Command, to: &Header) -> Header {
    Header {
        dimension: to.dimension,
        count: to.count,
        step: to.step,
        iteration: to.iteration,
        time: to.time,
        dt: to.dt,
        ..endpoint.header(command)
    }
}

/// Length check of a received payload.
pub(crate) fn expect_len(
    sample: &Received,
    expected: usize,
    what: &str,
) -> Result<(), DriverError> {
    let got = sample.payload().len();
    if got == expected {
        Ok(())
    } else {
        Err(DriverError::Protocol(format!(
            "{what}: payload has {got} values, expected {expected}"
        )))
    }
}

/// Encodes a declaration: positions (count × dimension), volumes (count), flags (count, as
/// exact small integers in f64).
pub fn encode_geometry(geometry: &Geometry, out: &mut [f64]) {
    let n = geometry.count();
    let d = geometry.dimension;
    out[..n * d].copy_from_slice(&geometry.positions);
    out[n * d..n * d + n].copy_from_slice(&geometry.volumes);
    for (o, f) in out[n * d + n..].iter_mut().zip(&geometry.flags) {
        *o = f64::from(*f);
    }
}

/// Decodes and checks a structure's declaration message.
pub fn decode_geometry(header: &Header, payload: &[f64]) -> Result<Geometry, DriverError> {
    let d = header.dimension as usize;
    let n = header.count as usize;
    if !(2..=3).contains(&d) {
        return Err(DriverError::Refused {
            status: Status::DimensionMismatch,
            text: format!("declared dimension {d} is not 2 or 3"),
        });
    }
    if payload.len() != n * (d + 2) {
        return Err(DriverError::Refused {
            status: Status::CountMismatch,
            text: format!(
                "declaration of {n} particles in {d}D must hold {} values, has {}",
                n * (d + 2),
                payload.len()
            ),
        });
    }
    if let Some(i) = first_non_finite(payload) {
        return Err(DriverError::Refused {
            status: Status::NonFinite,
            text: format!("declaration value {i} is not finite"),
        });
    }
    let flags = payload[n * d + n..].iter().map(|f| *f as u32).collect();
    Ok(Geometry {
        dimension: d,
        positions: payload[..n * d].to_vec(),
        volumes: payload[n * d..n * d + n].to_vec(),
        flags,
    })
}

pub(crate) fn check_version(header: &Header, from: Role) -> Result<(), DriverError> {
    if header.protocol_version == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(DriverError::Refused {
            status: Status::VersionMismatch,
            text: format!(
                "{} speaks protocol version {}, this process version {PROTOCOL_VERSION}",
                from.name(),
                header.protocol_version
            ),
        })
    }
}

pub(crate) fn solver_error(role: Role, h: &Header, e: HandlerError) -> DriverError {
    DriverError::Solver {
        role,
        step: h.step,
        iteration: h.iteration,
        message: e.to_string(),
    }
}

/// Reports an error to the peers (unless it came from them) and returns it.
pub(crate) fn fail(endpoint: &mut Endpoint, error: DriverError) -> DriverError {
    if !error.came_from_peer() {
        endpoint.abort(error.status(), &error.to_string());
    }
    error
}

/// Messages a role never reads (everything else it reads or keeps for later):
///
/// | reader    | from the coupler             | from the fluid        | from the structure       |
/// |-----------|------------------------------|-----------------------|--------------------------|
/// | fluid     | Iterate, AcceptStep, Finish  | —                     | Initialize, AcceptStep   |
/// | structure | AcceptStep, Finish           | Iterate               | —                        |
/// | coupler   | —                            | all                   | all                      |
///
/// Abort is always read.
fn ignored(role: Role) -> fn(Role, &Header) -> bool {
    use Command::*;
    match role {
        Role::Structure => |from, h| {
            let read = match from {
                Role::Coupler => matches!(h.command(), Some(AcceptStep | Finish)),
                _ => h.command() == Some(Iterate),
            };
            !read
        },
        Role::Fluid => |from, h| {
            let read = match from {
                Role::Coupler => matches!(h.command(), Some(Iterate | AcceptStep | Finish)),
                _ => matches!(h.command(), Some(Initialize | AcceptStep)),
            };
            !read
        },
        Role::Coupler => |_, _| false,
    }
}

pub(crate) fn connect(role: Role, options: &ConnectOptions) -> Result<Endpoint, DriverError> {
    let mut endpoint = Endpoint::connect(role, &options.run_id, options.timeouts)?;
    endpoint.set_protocol_version(options.protocol_version);
    endpoint.set_ignore(ignored(role));
    Ok(endpoint)
}

/// Timings reported by the solvers for one exchange.
#[derive(Debug, Clone, Copy, Default)]
pub struct ExchangeTimes {
    /// Seconds the fluid solver computed.
    pub fluid: f64,
    /// Seconds the structure solver computed.
    pub structure: f64,
    /// Wall-clock seconds of the whole exchange as seen by the coupler.
    pub wall: f64,
    /// Iterate: wall-clock seconds from the send until the fluid's forces were read (the
    /// fluid leg; the structure leg is the rest of `wall`). 0 for an Accept.
    pub fluid_leg: f64,
}

/// The coupler's side of the exchange.
pub struct CouplerLink {
    endpoint: Endpoint,
    geometry: Option<Geometry>,
}

impl fmt::Debug for CouplerLink {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CouplerLink")
            .field("endpoint", &self.endpoint)
            .finish()
    }
}

impl CouplerLink {
    /// Connects the coupler for run `options.run_id`.
    pub fn connect(options: &ConnectOptions) -> Result<CouplerLink, DriverError> {
        Ok(CouplerLink {
            endpoint: connect(Role::Coupler, options)?,
            geometry: None,
        })
    }

    /// Waits for the structure's declaration and the fluid's acknowledgement, and checks that
    /// both speak this protocol version, use `dimension` (when given) and agree on the
    /// particle count. On any mismatch both participants are told to abort.
    pub fn handshake(&mut self, dimension: Option<usize>) -> Result<&Geometry, DriverError> {
        let result = self.handshake_inner(dimension);
        result.map_err(|e| fail(&mut self.endpoint, e))?;
        Ok(self.geometry.as_ref().expect("set by the handshake"))
    }

    fn handshake_inner(&mut self, dimension: Option<usize>) -> Result<(), DriverError> {
        let startup = self.endpoint.timeouts().startup;
        let is_init = |_: Role, h: &Header| h.command() == Some(Command::Initialize);
        let (_, declaration) = self.endpoint.receive_within(
            Role::Structure,
            move |from, h| from == Role::Structure && is_init(from, h),
            startup,
        )?;
        let dh = *declaration.user_header();
        check_version(&dh, Role::Structure)?;
        let geometry = decode_geometry(&dh, declaration.payload())?;
        drop(declaration);
        if let Some(expected) = dimension
            && geometry.dimension != expected
        {
            return Err(DriverError::Refused {
                status: Status::DimensionMismatch,
                text: format!(
                    "structure declares {}D particles, the scene is {expected}D",
                    geometry.dimension
                ),
            });
        }
        let (_, ack) = self.endpoint.receive_within(
            Role::Fluid,
            move |from, h| from == Role::Fluid && is_init(from, h),
            startup,
        )?;
        let ah = *ack.user_header();
        check_version(&ah, Role::Fluid)?;
        if ah.status() != Status::Ok {
            return Err(DriverError::Refused {
                status: ah.status(),
                text: ah.text(),
            });
        }
        if ah.count != dh.count {
            return Err(DriverError::Refused {
                status: Status::CountMismatch,
                text: format!(
                    "fluid acknowledges {} fictitious particles, structure declares {}",
                    ah.count, dh.count
                ),
            });
        }
        if ah.dimension != dh.dimension {
            return Err(DriverError::Refused {
                status: Status::DimensionMismatch,
                text: format!(
                    "fluid runs in {}D, structure declares {}D",
                    ah.dimension, dh.dimension
                ),
            });
        }
        self.geometry = Some(geometry);
        Ok(())
    }

    /// The declared fictitious particles (after the handshake).
    pub fn geometry(&self) -> Option<&Geometry> {
        self.geometry.as_ref()
    }

    fn header(&self, command: Command, info: &StepInfo) -> Header {
        let g = self.geometry.as_ref().expect("handshake first");
        Header {
            dimension: g.dimension as u32,
            count: g.count() as u64,
            step: info.step,
            iteration: u64::from(info.iteration),
            time: info.time,
            dt: info.dt,
            ..self.endpoint.header(command)
        }
    }

    fn matches(h: &Header, command: Command, info: &StepInfo) -> bool {
        h.command() == Some(command)
            && h.step == info.step
            && h.iteration == u64::from(info.iteration)
    }

    /// One coupling iteration: sends `velocities` to the fluid and returns the structure's
    /// unrelaxed velocities ũ (zero-copy; drop the sample before the next call).
    pub fn iterate(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
    ) -> Result<(Received, ExchangeTimes), DriverError> {
        let result = self.iterate_inner(info, velocities);
        result.map_err(|e| fail(&mut self.endpoint, e))
    }

    fn iterate_inner(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
    ) -> Result<(Received, ExchangeTimes), DriverError> {
        let start = Instant::now();
        let header = self.header(Command::Iterate, info);
        let len = velocities.len();
        self.endpoint.send(header, velocities)?;
        let info = *info;
        let (_, forces) = self.endpoint.receive(Role::Fluid, move |from, h| {
            from == Role::Fluid && Self::matches(h, Command::Iterate, &info)
        })?;
        let fluid = forces.user_header().compute_seconds;
        drop(forces);
        let fluid_leg = start.elapsed().as_secs_f64();
        let (_, reply) = self.endpoint.receive(Role::Structure, move |from, h| {
            from == Role::Structure && Self::matches(h, Command::Iterate, &info)
        })?;
        expect_len(&reply, len, "structure velocities")?;
        if let Some(index) = first_non_finite(reply.payload()) {
            return Err(DriverError::NonFinite {
                role: Role::Structure,
                what: "velocities",
                step: info.step,
                iteration: u64::from(info.iteration),
                index,
            });
        }
        let times = ExchangeTimes {
            fluid,
            structure: reply.user_header().compute_seconds,
            wall: start.elapsed().as_secs_f64(),
            fluid_leg,
        };
        Ok((reply, times))
    }

    /// Accepts the step with the interface velocities `velocities`; returns when both solvers
    /// have stored their state at t^{n+1}.
    pub fn accept(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
    ) -> Result<ExchangeTimes, DriverError> {
        let result = self.accept_inner(info, velocities);
        result.map_err(|e| fail(&mut self.endpoint, e))
    }

    fn accept_inner(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
    ) -> Result<ExchangeTimes, DriverError> {
        let start = Instant::now();
        self.endpoint
            .send(self.header(Command::AcceptStep, info), velocities)?;
        let step = info.step;
        let accepted = move |h: &Header| h.command() == Some(Command::AcceptStep) && h.step == step;
        let (_, s) = self.endpoint.receive(Role::Structure, move |from, h| {
            from == Role::Structure && accepted(h)
        })?;
        let structure = s.user_header().compute_seconds;
        drop(s);
        let (_, f) = self.endpoint.receive(Role::Fluid, move |from, h| {
            from == Role::Fluid && accepted(h)
        })?;
        let fluid = f.user_header().compute_seconds;
        Ok(ExchangeTimes {
            fluid,
            structure,
            wall: start.elapsed().as_secs_f64(),
            fluid_leg: 0.0,
        })
    }

    /// Ends the run: both solvers flush their outputs and acknowledge.
    pub fn finish(&mut self, info: &StepInfo) -> Result<(), DriverError> {
        let result = (|| {
            self.endpoint
                .send(self.header(Command::Finish, info), &[])?;
            for peer in [Role::Fluid, Role::Structure] {
                self.endpoint.receive(peer, move |from, h| {
                    from == peer && h.command() == Some(Command::Finish)
                })?;
                self.endpoint.mark_departed(peer);
            }
            Ok(())
        })();
        result.map_err(|e| fail(&mut self.endpoint, e))
    }

    /// Tells both solvers to stop because of `status` / `text`.
    pub fn abort(&mut self, status: Status, text: &str) {
        self.endpoint.abort(status, text);
    }
}
