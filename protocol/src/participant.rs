//! The participant API: what a solver calls when it owns its time loop (in the spirit of
//! preCICE's `Participant`), and the two ready-made loops [`drive_fluid`] and
//! [`drive_structure`] that run a [`FluidHandler`] or a [`StructureHandler`] with it.
//!
//! ```text
//! let mut p = Participant::connect(Role::Structure, &options)?;
//! p.declare(&geometry)?;                       // the fluid: p.receive_declaration(), p.acknowledge(..)
//! loop {
//!     match p.advance()? {                     // waits for the coupler's next command
//!         Action::Iterate(info) => {
//!             if p.requires_rollback() { /* restore the state at the start of the step */ }
//!             p.respond(len, |forces, velocities| solve(forces, velocities))?;   // read → write
//!         }
//!         Action::Accept(info) => p.respond(len, |_, positions_and_volumes| commit(..))?,
//!         Action::Finish => break,
//!     }
//! }
//! p.finalize()?;                               // acknowledges Finish, leaves cleanly
//! ```
//!
//! Every error is returned; [`Participant::abort`] tells the peers (an error that came from a
//! peer's Abort is not echoed back).

use crate::driver::{
    ConnectOptions, DriverError, ParticipantStats, check_version, connect, decode_geometry,
    encode_geometry, expect_len, fail, first_non_finite, info_of, reply_header, solver_error,
};
use crate::handler::{FluidHandler, Geometry, HandlerError, StepInfo, StructureHandler};
use crate::transport::{Endpoint, LINGER, Received};
use crate::wire::{Command, Header, Role, Status};
use std::fmt;
use std::time::Instant;

/// What the coupler asks for next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Compute one coupling iteration from the state at the start of the step: read the input
    /// buffer, write the output buffer ([`Participant::respond`]).
    Iterate(StepInfo),
    /// Commit the last iteration as the state at `info.time` and answer
    /// ([`Participant::respond`] for the structure, [`Participant::respond_accept_fluid`] for
    /// the fluid).
    Accept(StepInfo),
    /// The run ends normally: flush outputs, then [`Participant::finalize`].
    Finish,
}

/// One solver's connection to a run.
pub struct Participant {
    endpoint: Endpoint,
    role: Role,
    /// Particle count and dimension, known after the handshake.
    shape: Option<(usize, usize)>,
    /// The message being answered.
    current: Option<Received>,
    stats: ParticipantStats,
    /// The fluid refused the declaration: that answer was the last message (no Abort after it).
    refused: bool,
}

impl fmt::Debug for Participant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Participant")
            .field("role", &self.role)
            .field("shape", &self.shape)
            .finish()
    }
}

impl Participant {
    /// Connects as `role` (fluid or structure) and waits until the peers are there.
    pub fn connect(role: Role, options: &ConnectOptions) -> Result<Participant, DriverError> {
        if role == Role::Coupler {
            return Err(DriverError::Protocol(
                "the coupler connects with CouplerLink".into(),
            ));
        }
        Ok(Participant {
            endpoint: connect(role, options)?,
            role,
            shape: None,
            current: None,
            stats: ParticipantStats::default(),
            refused: false,
        })
    }

    pub fn role(&self) -> Role {
        self.role
    }

    /// Structure: sends the declaration of the fictitious particles.
    pub fn declare(&mut self, geometry: &Geometry) -> Result<(), DriverError> {
        let (n, d) = (geometry.count(), geometry.dimension);
        if geometry.positions.len() != n * d || geometry.flags.len() != n {
            return Err(DriverError::Protocol(format!(
                "declared geometry is inconsistent: {n} volumes, {} positions, {} flags",
                geometry.positions.len(),
                geometry.flags.len()
            )));
        }
        let mut header = self.endpoint.header(Command::Initialize);
        header.dimension = d as u32;
        header.count = n as u64;
        self.endpoint
            .send_with::<DriverError>(header, n * (d + 2), |buf, _| {
                encode_geometry(geometry, buf);
                Ok(())
            })??;
        self.shape = Some((n, d));
        Ok(())
    }

    /// Fluid: waits for the structure's declaration and checks it. On an error the
    /// declaration is refused (the coupler then stops the run).
    pub fn receive_declaration(&mut self) -> Result<Geometry, DriverError> {
        let startup = self.endpoint.timeouts().startup;
        let (_, declaration) = self.endpoint.receive_within(
            Role::Structure,
            |from, h| from == Role::Structure && h.command() == Some(Command::Initialize),
            startup,
        )?;
        let header = *declaration.user_header();
        let geometry = check_version(&header, Role::Structure)
            .and_then(|()| decode_geometry(&header, declaration.payload()));
        self.current = Some(declaration);
        if let Err(e) = &geometry {
            self.refuse(e);
        }
        geometry
    }

    /// Fluid: accepts the declaration (`Ok`) or refuses it with a reason.
    pub fn acknowledge(&mut self, verdict: Result<(), String>) -> Result<(), DriverError> {
        let declaration = self.current.take().ok_or_else(|| {
            DriverError::Protocol("acknowledge before receive_declaration".into())
        })?;
        let header = *declaration.user_header();
        drop(declaration);
        if let Err(text) = verdict {
            let error = DriverError::Refused {
                status: Status::SolverError,
                text: format!("fluid refused the declaration: {text}"),
            };
            self.refuse_header(&header, &error);
            return Err(error);
        }
        self.endpoint.send(
            reply_header(&self.endpoint, Command::Initialize, &header),
            &[],
        )?;
        self.shape = Some((header.count as usize, header.dimension as usize));
        Ok(())
    }

    fn refuse(&mut self, error: &DriverError) {
        if let Some(header) = self.current.take().map(|s| *s.user_header()) {
            self.refuse_header(&header, error);
        }
    }

    fn refuse_header(&mut self, to: &Header, error: &DriverError) {
        let mut ack = reply_header(&self.endpoint, Command::Initialize, to);
        ack.status = error.status() as u32;
        match error {
            DriverError::Refused { text, .. } => ack.set_text(text),
            other => ack.set_text(&other.to_string()),
        }
        let _ = self.endpoint.send(ack, &[]);
        self.refused = true;
    }

    /// Waits for the coupler's next command.
    pub fn advance(&mut self) -> Result<Action, DriverError> {
        let (n, d) = self
            .shape
            .ok_or_else(|| DriverError::Protocol("advance before the handshake".into()))?;
        self.current = None;
        let waited = Instant::now();
        let role = self.role;
        let (from, sample) = self.endpoint.receive(Role::Coupler, move |from, h| {
            matches!(
                (role, from, h.command()),
                (Role::Structure, Role::Fluid, Some(Command::Iterate))
                    | (
                        Role::Structure,
                        Role::Coupler,
                        Some(Command::AcceptStep | Command::Finish)
                    )
                    | (
                        Role::Fluid,
                        Role::Coupler,
                        Some(Command::Iterate | Command::AcceptStep | Command::Finish)
                    )
            )
        })?;
        self.stats.wait_seconds += waited.elapsed().as_secs_f64();
        let h = *sample.user_header();
        let action = match h.command() {
            Some(Command::Iterate) => {
                let what = if from == Role::Fluid {
                    "forces"
                } else {
                    "velocities"
                };
                expect_len(&sample, n * d, what)?;
                if let Some(index) = first_non_finite(sample.payload()) {
                    return Err(DriverError::NonFinite {
                        role: from,
                        what,
                        step: h.step,
                        iteration: h.iteration,
                        index,
                    });
                }
                Action::Iterate(info_of(&h))
            }
            Some(Command::AcceptStep) => Action::Accept(info_of(&h)),
            _ => Action::Finish,
        };
        self.current = Some(sample);
        Ok(action)
    }

    /// True when the current Iterate is not the first of its step: restore the state at the
    /// start of the step before computing.
    pub fn requires_rollback(&self) -> bool {
        self.current
            .as_ref()
            .map(|s| {
                s.user_header().command() == Some(Command::Iterate) && s.user_header().iteration > 0
            })
            .unwrap_or(false)
    }

    /// The payload of the current command: the forces (structure) or the imposed velocities
    /// (fluid) of an Iterate, the imposed velocities of an Accept.
    pub fn input(&self) -> &[f64] {
        self.current.as_ref().map(|s| s.payload()).unwrap_or(&[])
    }

    /// Answers the current Iterate (or the structure's Accept) with `len` values written by
    /// `fill(input, output)` straight into shared memory; non-finite output is an error.
    pub fn respond(
        &mut self,
        len: usize,
        fill: impl FnOnce(&[f64], &mut [f64]) -> Result<(), HandlerError>,
    ) -> Result<(), DriverError> {
        let sample = self
            .current
            .take()
            .ok_or_else(|| DriverError::Protocol("respond without a command".into()))?;
        let h = *sample.user_header();
        let command = h.command().unwrap_or(Command::Iterate);
        let compute = Instant::now();
        let role = self.role;
        let reply = reply_header(&self.endpoint, command, &h);
        self.endpoint.send_with(reply, len, |out, reply| {
            fill(sample.payload(), out).map_err(|e| solver_error(role, &h, e))?;
            if let Some(index) = first_non_finite(out) {
                let what = match (role, command) {
                    (Role::Fluid, _) => "forces",
                    (_, Command::AcceptStep) => "geometry",
                    _ => "velocities",
                };
                return Err(DriverError::NonFinite {
                    role,
                    what,
                    step: h.step,
                    iteration: h.iteration,
                    index,
                });
            }
            reply.compute_seconds = compute.elapsed().as_secs_f64();
            Ok(())
        })??;
        self.count(command, compute);
        Ok(())
    }

    /// Fluid: answers the current Accept. Waits for the structure's positions and volumes at
    /// t^{n+1}, then calls `commit(imposed velocities, positions, volumes)`.
    pub fn respond_accept_fluid(
        &mut self,
        commit: impl FnOnce(&[f64], &[f64], &[f64]) -> Result<(), HandlerError>,
    ) -> Result<(), DriverError> {
        let (n, d) = self
            .shape
            .ok_or_else(|| DriverError::Protocol("accept before the handshake".into()))?;
        let sample = self
            .current
            .take()
            .ok_or_else(|| DriverError::Protocol("accept without a command".into()))?;
        let h = *sample.user_header();
        expect_len(&sample, n * d, "accepted velocities")?;
        let step = h.step;
        let (_, geometry) = self.endpoint.receive(Role::Structure, move |from, g| {
            from == Role::Structure && g.command() == Some(Command::AcceptStep) && g.step == step
        })?;
        expect_len(&geometry, n * d + n, "accepted geometry")?;
        if let Some(index) = first_non_finite(geometry.payload()) {
            return Err(DriverError::NonFinite {
                role: Role::Structure,
                what: "geometry",
                step,
                iteration: h.iteration,
                index,
            });
        }
        let compute = Instant::now();
        let (positions, volumes) = geometry.payload().split_at(n * d);
        commit(sample.payload(), positions, volumes).map_err(|e| solver_error(self.role, &h, e))?;
        let mut reply = reply_header(&self.endpoint, Command::AcceptStep, &h);
        reply.compute_seconds = compute.elapsed().as_secs_f64();
        self.endpoint.send(reply, &[])?;
        self.count(Command::AcceptStep, compute);
        Ok(())
    }

    fn count(&mut self, command: Command, compute: Instant) {
        self.stats.compute_seconds += compute.elapsed().as_secs_f64();
        match command {
            Command::Iterate => self.stats.iterations += 1,
            Command::AcceptStep => self.stats.steps += 1,
            _ => {}
        }
    }

    /// After [`Action::Finish`]: acknowledges it and leaves once the coupler has read it.
    pub fn finalize(mut self) -> Result<ParticipantStats, DriverError> {
        let sample = self
            .current
            .take()
            .ok_or_else(|| DriverError::Protocol("finalize before Finish".into()))?;
        let h = *sample.user_header();
        drop(sample);
        self.endpoint
            .send(reply_header(&self.endpoint, Command::Finish, &h), &[])?;
        self.endpoint.linger(&[Role::Coupler], LINGER);
        Ok(self.stats)
    }

    /// Tells the peers why this participant stops (unless the error is a peer's own Abort),
    /// and returns the error. After a refused declaration nothing more is sent: the refusal
    /// was the answer, and the participant stays until the coupler has read it and stopped
    /// the run.
    pub fn abort(&mut self, error: DriverError) -> DriverError {
        self.current = None;
        if self.refused {
            self.endpoint.linger(&[Role::Coupler], LINGER);
            return error;
        }
        fail(&mut self.endpoint, error)
    }
}

/// Runs `handler` as the structure participant until the coupler says Finish.
pub fn drive_structure(
    options: &ConnectOptions,
    handler: &mut dyn StructureHandler,
) -> Result<ParticipantStats, DriverError> {
    let mut p = Participant::connect(Role::Structure, options)?;
    let result = (|| {
        let geometry = handler.declare().map_err(|e| DriverError::Solver {
            role: Role::Structure,
            step: 0,
            iteration: 0,
            message: e.to_string(),
        })?;
        let (n, d) = (geometry.count(), geometry.dimension);
        p.declare(&geometry)?;
        loop {
            match p.advance()? {
                Action::Iterate(info) => p.respond(n * d, |forces, velocities| {
                    handler.iterate(&info, forces, velocities)
                })?,
                Action::Accept(info) => p.respond(n * d + n, |_, out| {
                    let (positions, volumes) = out.split_at_mut(n * d);
                    handler.accept(&info, positions, volumes)
                })?,
                Action::Finish => {
                    handler.finish().map_err(|e| DriverError::Solver {
                        role: Role::Structure,
                        step: 0,
                        iteration: 0,
                        message: e.to_string(),
                    })?;
                    return Ok(());
                }
            }
        }
    })();
    match result {
        Ok(()) => p.finalize(),
        Err(e) => Err(p.abort(e)),
    }
}

/// Runs `handler` as the fluid participant until the coupler says Finish.
pub fn drive_fluid(
    options: &ConnectOptions,
    handler: &mut dyn FluidHandler,
) -> Result<ParticipantStats, DriverError> {
    let mut p = Participant::connect(Role::Fluid, options)?;
    let result = (|| {
        let geometry = p.receive_declaration()?;
        let (n, d) = (geometry.count(), geometry.dimension);
        p.acknowledge(handler.initialize(&geometry).map_err(|e| e.to_string()))?;
        drop(geometry);
        loop {
            match p.advance()? {
                Action::Iterate(info) => p.respond(n * d, |velocities, forces| {
                    handler.iterate(&info, velocities, forces)
                })?,
                Action::Accept(info) => {
                    p.respond_accept_fluid(|velocities, positions, volumes| {
                        handler.accept(&info, velocities, positions, volumes)
                    })?
                }
                Action::Finish => {
                    handler.finish().map_err(|e| DriverError::Solver {
                        role: Role::Fluid,
                        step: 0,
                        iteration: 0,
                        message: e.to_string(),
                    })?;
                    return Ok(());
                }
            }
        }
    })();
    match result {
        Ok(()) => p.finalize(),
        Err(e) => Err(p.abort(e)),
    }
}
