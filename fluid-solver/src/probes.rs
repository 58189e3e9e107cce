//! What a fluid run measures at every output step (`fluid-probes.csv`).
//!
//! Columns, SI units (extensive quantities per unit depth in 2D):
//! * `time` (s), `max_speed` (m/s) of the fluid particles;
//! * `kinetic_energy` Σ ½ ρ V |u|² and `potential_energy` Σ ρ V (−g · x) (J; datum x = 0);
//! * `volume_error`: ρ̄⁰/ρ̄ − 1, the change of the liquid's volume measured by the mean
//!   kernel-summation number density ρ̄ = mean Σ_j V_j W_ij of the fluid particles away from
//!   the free surface (neither on it nor next to it), relative to its value ρ̄⁰ at the first
//!   output. Particle volumes are fixed, so compression shows only as particles crowding
//!   (ρ̄ > ρ̄⁰) and expansion as voids opening (ρ̄ < ρ̄⁰);
//! * `bottom_pressure` (Pa): mean pressure of the lowest fluid layer;
//! * `force_x`, `force_y` (, `force_z`) (N): total fluid force on the fictitious particles;
//! * one column per `[[fluid.probes]]` entry (`front`, `surface`, `center`: m).

use crate::neighbours::Neighbours;
use crate::operators::Stencil;
use crate::solver::FluidSolver;
use protocol::scene::fluid::{FluidProbe, FluidProbeKind, parse_side};
use rayon::prelude::*;

/// Fluid neighbours a particle needs within the kernel support to count for a front.
const FRONT_NEIGHBOURS: usize = 4;

/// One row of `fluid-probes.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Measures {
    /// Column names, `time` first.
    pub names: Vec<String>,
    /// Values in the order of `names`.
    pub values: Vec<f64>,
}

/// The probes of one run; keeps the reference density of `volume_error`.
#[derive(Debug, Clone, Default)]
pub struct Probes {
    probes: Vec<FluidProbe>,
    reference_density: Option<f64>,
}

impl Probes {
    /// The scene's `[[fluid.probes]]`.
    pub fn new(probes: Vec<FluidProbe>) -> Self {
        Self {
            probes,
            reference_density: None,
        }
    }

    /// Measures the solver's state at tⁿ.
    pub fn measure<const D: usize>(&mut self, solver: &FluidSolver<D>) -> Measures {
        let p = &solver.particles;
        let nf = p.fluid_count;
        let Energies {
            max_speed,
            kinetic,
            potential,
            ..
        } = energies(solver);
        let neighbours = Neighbours::build(p, solver.settings.kernel.support_radius());
        let stencil = Stencil {
            particles: p,
            neighbours: &neighbours,
            kernel: &solver.settings.kernel,
        };
        let density = mean_interior_density(solver, stencil);
        let reference = *self.reference_density.get_or_insert(density);
        let vertical = D - 1;
        let bottom = (0..nf)
            .map(|i| p.x(i)[vertical])
            .fold(f64::INFINITY, f64::min);
        let layer: Vec<f64> = (0..nf)
            .filter(|&i| p.x(i)[vertical] < bottom + 0.5 * solver.settings.spacing)
            .map(|i| p.pressure[i])
            .collect();
        let bottom_pressure = layer.iter().sum::<f64>() / layer.len().max(1) as f64;
        let mut force = [0.0; D];
        for f in solver.forces.chunks(D) {
            for a in 0..D {
                force[a] += f[a];
            }
        }
        let mut names: Vec<String> = [
            "time",
            "max_speed",
            "kinetic_energy",
            "potential_energy",
            "volume_error",
            "bottom_pressure",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let mut values = vec![
            solver.time,
            max_speed,
            kinetic,
            potential,
            if density > 0.0 {
                reference / density - 1.0
            } else {
                0.0
            },
            bottom_pressure,
        ];
        for (a, name) in ["force_x", "force_y", "force_z"].iter().enumerate().take(D) {
            names.push(name.to_string());
            values.push(force[a]);
        }
        for probe in &self.probes {
            names.push(probe.name.clone());
            values.push(match probe.kind {
                FluidProbeKind::Front => front(solver, &neighbours, &probe.direction),
                FluidProbeKind::Surface => surface(solver, &probe.at),
                FluidProbeKind::Center => center(solver, &probe.direction),
            });
        }
        Measures { names, values }
    }
}

/// The fluid particles' largest speed, kinetic energy Σ ½ ρ V |u|², potential energy
/// Σ ρ V (−g · x) (datum x = 0) and mass Σ ρ V, each summed in index order.
pub(crate) struct Energies {
    pub max_speed: f64,
    pub kinetic: f64,
    pub potential: f64,
    pub mass: f64,
}

/// [`Energies`] of `solver`'s fluid particles (the probes' columns and the energy guard).
pub(crate) fn energies<const D: usize>(solver: &FluidSolver<D>) -> Energies {
    let p = &solver.particles;
    let rho = solver.settings.rest_density;
    let g = gravity(solver);
    let (max_speed, kinetic, potential, mass) = ordered_fold(
        p.fluid_count,
        (0.0, 0.0, 0.0, 0.0),
        |i| {
            let u2: f64 = p.u(i).iter().map(|v| v * v).sum();
            let m = rho * p.volume[i];
            Some((u2.sqrt(), 0.5 * m * u2, m * height(&g, &p.x(i)), m))
        },
        |a, b| (a.0.max(b.0), a.1 + b.1, a.2 + b.2, a.3 + b.3),
    );
    Energies {
        max_speed,
        kinetic,
        potential,
        mass,
    }
}

/// The gravity stage's acceleration (zero without it).
pub(crate) fn gravity<const D: usize>(solver: &FluidSolver<D>) -> [f64; D] {
    solver.stages.gravity.as_ref().map_or([0.0; D], |g| {
        std::array::from_fn(|a| g.acceleration.get(a).copied().unwrap_or(0.0))
    })
}

/// −g · x: the height above the datum x = 0 times |g|.
pub(crate) fn height<const D: usize>(g: &[f64; D], x: &[f64; D]) -> f64 {
    (0..D).map(|a| -g[a] * x[a]).sum()
}

/// Mean Σ_j V_j W_ij (self included) of the fluid particles neither on the free surface nor
/// next to it (all fluid particles without the free-surface stage).
fn mean_interior_density<const D: usize>(solver: &FluidSolver<D>, stencil: Stencil<'_, D>) -> f64 {
    let p = stencil.particles;
    let nf = p.fluid_count;
    let free = match &solver.stages.free_surface {
        Some(stage) => stage.detect(stencil),
        None => vec![false; nf],
    };
    let kernel = stencil.kernel;
    let interior = |i: usize| {
        !free[i]
            && !stencil
                .neighbours
                .of(i)
                .iter()
                .any(|&j| (j as usize) < nf && free[j as usize])
    };
    let density = |i: usize| {
        let xi = p.x(i);
        let own = p.volume[i] * kernel.value(0.0);
        let sum: f64 = stencil
            .neighbours
            .of(i)
            .iter()
            .map(|&j| {
                let r = crate::operators::distance(&xi, &p.x(j as usize));
                p.volume[j as usize] * kernel.value(r)
            })
            .sum();
        own + sum
    };
    let (sum, count) = ordered_fold(
        nf,
        (0.0, 0usize),
        |i| interior(i).then(|| (density(i), 1)),
        |a, b| (a.0 + b.0, a.1 + b.1),
    );
    if count == 0 { 0.0 } else { sum / count as f64 }
}

/// The `front` probe: signed coordinate along `direction` of the leading bulk particle + d/2.
fn front<const D: usize>(solver: &FluidSolver<D>, neighbours: &Neighbours, direction: &str) -> f64 {
    let p = &solver.particles;
    let nf = p.fluid_count;
    let Some((axis, sign)) = parse_side(direction, D) else {
        return f64::NAN;
    };
    let lead = (0..nf)
        .into_par_iter()
        .filter(|&i| {
            neighbours
                .of(i)
                .iter()
                .filter(|&&j| (j as usize) < nf)
                .count()
                >= FRONT_NEIGHBOURS
        })
        .map(|i| sign * p.x(i)[axis])
        .reduce(|| f64::NEG_INFINITY, f64::max);
    sign * (lead + 0.5 * solver.settings.spacing)
}

/// The `surface` probe: the highest fluid particle within one spacing of the vertical line
/// through `at`, + d/2 (NaN where no fluid is there).
fn surface<const D: usize>(solver: &FluidSolver<D>, at: &[f64]) -> f64 {
    let p = &solver.particles;
    let d = solver.settings.spacing;
    let vertical = D - 1;
    let top = (0..p.fluid_count)
        .into_par_iter()
        .filter(|&i| {
            let x = p.x(i);
            (0..vertical).map(|a| (x[a] - at[a]).powi(2)).sum::<f64>() < d * d
        })
        .map(|i| p.x(i)[vertical])
        .reduce(|| f64::NEG_INFINITY, f64::max);
    if top.is_finite() {
        top + 0.5 * d
    } else {
        f64::NAN
    }
}

/// The `center` probe: the mass-weighted mean coordinate of the fluid along the axis of
/// `direction`.
fn center<const D: usize>(solver: &FluidSolver<D>, direction: &str) -> f64 {
    let p = &solver.particles;
    let Some((axis, _)) = parse_side(direction, D) else {
        return f64::NAN;
    };
    let (moment, volume) = ordered_fold(
        p.fluid_count,
        (0.0, 0.0),
        |i| Some((p.volume[i] * p.x(i)[axis], p.volume[i])),
        |a, b| (a.0 + b.0, a.1 + b.1),
    );
    moment / volume
}

/// Folds `item(i)` (skipped where `None`) over `0..n` with `combine`: in parallel over fixed
/// chunks of 1 024 particles, whose results are then combined in order, so that a probe's
/// sums have the same bits however rayon schedules the chunks. (An unordered parallel
/// reduction splits where threads steal work: the mean density of `volume_error` differed in
/// the 8th digit between two builds whose dynamics were bit-identical.)
fn ordered_fold<T: Copy + Send + Sync>(
    n: usize,
    identity: T,
    item: impl Fn(usize) -> Option<T> + Sync,
    combine: impl Fn(T, T) -> T + Sync,
) -> T {
    const CHUNK: usize = 1024;
    (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            (c * CHUNK..((c + 1) * CHUNK).min(n))
                .filter_map(&item)
                .fold(identity, &combine)
        })
        .collect::<Vec<T>>()
        .into_iter()
        .fold(identity, &combine)
}
