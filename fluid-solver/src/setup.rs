//! Building a solver from a scene (and, in coupled runs, the structure's geometry).

use crate::error::FluidError;
use crate::kernel::Kernel;
use crate::particles::{Particles, lattice};
use crate::solver::{FluidSolver, Settings};
use crate::stages::{
    Collisions, FictitiousBodies, FreeSurface, Gravity, Shifting, Stages, Viscosity, Walls,
};
use protocol::Geometry;
use protocol::scene::Scene;
use protocol::scene::fluid::{CollisionPartners, Effect, Fluid, WallContact, parse_side};

/// Settings and stages from the `[fluid]` and `[scene]` sections.
pub fn settings_and_stages(scene: &Scene) -> Result<(Settings, Stages), FluidError> {
    let fluid = scene
        .fluid()
        .map_err(|e| FluidError::Scene(e.to_string()))?;
    let info = &scene.scene;
    let kernel = Kernel::new(
        fluid.kernel.into(),
        fluid.smoothing_ratio * info.spacing,
        info.dimension,
    );
    let settings = Settings {
        rest_density: fluid.density,
        spacing: info.spacing,
        kernel,
        conditioning_floor: fluid.conditioning_floor,
        pressure_solver: fluid.pressure_solver,
        pressure_tolerance: fluid.pressure_tolerance,
        pressure_increment_tolerance: fluid.pressure_increment_tolerance,
        pressure_max_iterations: fluid.pressure_max_iterations as usize,
        pressure_refactor_iterations: fluid.pressure_refactor_iterations as usize,
        pressure_refactor_steps: fluid.pressure_refactor_steps,
        pressure_recycled_solutions: fluid.pressure_recycled_solutions as usize,
        pressure_lu_single_precision: fluid.pressure_lu_single_precision,
        pressure_lu_pivoting: fluid.pressure_lu_pivoting,
        pressure_lu_ordering: fluid.pressure_lu_ordering,
        courant: scene.time.courant,
        density_relaxation: fluid.density_relaxation,
        wall_density_relaxation: Some(fluid.wall_alpha()),
        pressure_peak_limit: fluid.pressure_peak_limit,
        pressure_peak_pairs: fluid.pressure_peak_pairs,
        reference_number_density: kernel.lattice_sum(info.spacing, info.dimension),
    };
    let stages = Stages {
        gravity: fluid.has(Effect::Gravity).then(|| Gravity {
            acceleration: info.gravity.clone(),
        }),
        viscosity: fluid.has(Effect::Viscosity).then_some(Viscosity {
            dynamic_viscosity: fluid.viscosity,
        }),
        free_surface: fluid.has(Effect::FreeSurface).then_some(FreeSurface {
            threshold: fluid.free_surface_threshold,
            cone_angle: fluid.free_surface_cone_angle,
            up: unit_up(fluid.has(Effect::Gravity), &info.gravity),
            damping: surface_damping(fluid, info),
        }),
        // The wall normals need the particles: see `solver`.
        walls: fluid.has(Effect::Walls).then(|| Walls {
            attached: fluid.wall_contact == WallContact::Attached,
            separation: fluid.wall_separation * info.spacing,
            ..Walls::default()
        }),
        bodies: fluid
            .has(Effect::FictitiousBodies)
            .then_some(FictitiousBodies),
        shifting: fluid.has(Effect::Shifting).then_some(Shifting {
            coefficient: fluid.shifting_coefficient,
        }),
        collisions: fluid.has(Effect::Collisions).then_some(Collisions {
            distance: fluid.collision_distance,
            restitution: fluid.collision_restitution,
            solids_only: fluid.collision_partners == CollisionPartners::Solids,
        }),
    };
    Ok((settings, stages))
}

/// ν_s = β √(|g| d) d of the free surface's normal viscous stress: β from
/// `fluid.free_surface_damping`, the speed of a gravity wave one spacing long as its velocity
/// scale (the scene check refuses β > 0 without the gravity effect).
fn surface_damping(fluid: &Fluid, info: &protocol::scene::SceneInfo) -> f64 {
    let g = info.gravity.iter().map(|v| v * v).sum::<f64>().sqrt();
    fluid.free_surface_damping * (g * info.spacing).sqrt() * info.spacing
}

/// The unit vector against gravity, or none without the gravity effect (or with g = 0).
fn unit_up(gravity_on: bool, gravity: &[f64]) -> Vec<f64> {
    let length = gravity.iter().map(|g| g * g).sum::<f64>().sqrt();
    if !gravity_on || length == 0.0 {
        return Vec::new();
    }
    gravity.iter().map(|g| -g / length).collect()
}

fn corner<const D: usize>(v: &[f64]) -> [f64; D] {
    std::array::from_fn(|a| v[a])
}

fn inside<const D: usize>(x: &[f64; D], min: &[f64], max: &[f64]) -> bool {
    (0..D).all(|a| x[a] > min[a] && x[a] < max[a])
}

/// A lattice point of a water block with a wave on top, stretched vertically from the
/// block's bottom so that the top face follows the wave; the volume scales with it.
fn stretched<const D: usize>(
    x: [f64; D],
    volume: f64,
    min: &[f64],
    max: &[f64],
    wave: &protocol::scene::fluid::Wave,
) -> ([f64; D], f64) {
    let vertical = D - 1;
    let height = max[vertical] - min[vertical];
    let phase = std::f64::consts::TAU * (x[0] - min[0]) / wave.length;
    let factor = (height + wave.amplitude * phase.cos()) / height;
    let mut y = x;
    y[vertical] = min[vertical] + (x[vertical] - min[vertical]) * factor;
    (y, volume * factor)
}

/// The particle set of a scene. Fictitious particles come from `geometry` (coupled runs)
/// or, without it, from `fluid.rigid_bodies`. Water lattice points inside a wall or body box
/// are dropped.
pub fn particles<const D: usize>(
    scene: &Scene,
    geometry: Option<&Geometry>,
) -> Result<Particles<D>, FluidError> {
    let fluid: &Fluid = scene
        .fluid()
        .map_err(|e| FluidError::Scene(e.to_string()))?;
    let d = scene.scene.spacing;
    if scene.scene.dimension != D {
        return Err(FluidError::Scene(format!(
            "scene.dimension is {}, solver built for {D}",
            scene.scene.dimension
        )));
    }
    let volume = d.powi(D as i32);
    let mut fictitious: Vec<([f64; D], f64, u32)> = Vec::new();
    let mut solid_boxes: Vec<(&[f64], &[f64])> = fluid
        .walls
        .iter()
        .map(|w| (&w.min[..], &w.max[..]))
        .collect();
    match geometry {
        Some(g) => {
            if g.dimension != D {
                return Err(FluidError::Geometry(format!(
                    "dimension {} does not match the scene's {D}",
                    g.dimension
                )));
            }
            if g.positions.len() != g.count() * D || g.flags.len() != g.count() {
                return Err(FluidError::Geometry(
                    "positions, volumes and flags have inconsistent lengths".into(),
                ));
            }
            if !fluid.has(Effect::FictitiousBodies) && g.count() > 0 {
                return Err(FluidError::Geometry(
                    "the structure declares fictitious particles but fluid.effects lacks \"fictitious-bodies\"".into(),
                ));
            }
            for k in 0..g.count() {
                fictitious.push((corner(&g.positions[k * D..]), g.volumes[k], g.flags[k]));
            }
        }
        None => {
            for body in &fluid.rigid_bodies {
                solid_boxes.push((&body.min, &body.max));
                let sides: Vec<(usize, f64)> = body
                    .free_sides
                    .iter()
                    .filter_map(|s| parse_side(s, D))
                    .collect();
                for x in lattice::<D>(corner(&body.min), corner(&body.max), d) {
                    let free = sides.iter().any(|&(axis, sign)| {
                        if sign < 0.0 {
                            x[axis] - body.min[axis] < d
                        } else {
                            body.max[axis] - x[axis] < d
                        }
                    });
                    fictitious.push((x, volume, if free { protocol::FLAG_FREE_SIDE } else { 0 }));
                }
            }
        }
    }
    let mut water = Vec::new();
    for block in &fluid.blocks {
        for x in lattice::<D>(corner(&block.min), corner(&block.max), d) {
            let (x, v) = match &block.wave {
                Some(wave) => stretched(x, volume, &block.min, &block.max, wave),
                None => (x, volume),
            };
            if !solid_boxes.iter().any(|(lo, hi)| inside(&x, lo, hi)) {
                water.push((x, v));
            }
        }
    }
    let mut walls = Vec::new();
    for wall in &fluid.walls {
        for x in lattice::<D>(corner(&wall.min), corner(&wall.max), d) {
            walls.push((x, volume));
        }
    }
    Ok(Particles::from_parts(&water, &walls, &fictitious))
}

/// A solver for `scene`, with the structure's fictitious particles when coupled.
pub fn solver<const D: usize>(
    scene: &Scene,
    geometry: Option<&Geometry>,
) -> Result<FluidSolver<D>, FluidError> {
    let (settings, mut stages) = settings_and_stages(scene)?;
    let particles = particles::<D>(scene, geometry)?;
    if let Some(geometry) = geometry {
        crate::declaration::check(scene, geometry, &particles)?;
    }
    if let Some(walls) = &stages.walls {
        stages.walls = Some(Walls::new(
            &particles,
            &settings.kernel,
            walls.attached,
            walls.separation,
        ));
    }
    Ok(FluidSolver::new(settings, stages, particles))
}
