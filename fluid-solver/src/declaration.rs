//! The fictitious particles a structure declares at the handshake, checked against the
//! scene before the fluid accepts them (PROTOCOL.md §3): a participant that lays its
//! particles out differently from the contract is refused with the reason, instead of
//! coupling a body the fluid misreads.
//!
//! * count: the scene's beams filled on the lattice, Σ (L/d)(h/d)(b/d in 3D);
//! * lattice: every particle at a lattice point of the fluid, the first water block's
//!   `min + (k + ½) d` in every axis;
//! * volume: the reference volume d^D (the declaration is the undeformed body);
//! * place: inside a beam's section box (axis-aligned beams), on no fluid or wall particle,
//!   and on no other fictitious particle.

use crate::error::FluidError;
use crate::particles::{Kind, Particles};
use protocol::Geometry;
use protocol::scene::Scene;
use std::collections::HashSet;

/// Relative tolerance of the lattice, volume and box tests.
const TOLERANCE: f64 = 1e-6;

/// Checks `geometry` against `scene`; `particles` is the fluid's particle set built with it.
pub fn check<const D: usize>(
    scene: &Scene,
    geometry: &Geometry,
    particles: &Particles<D>,
) -> Result<(), FluidError> {
    let refuse = |message: String| Err(FluidError::Geometry(message));
    let d = scene.scene.spacing;
    let count = geometry.count();
    if let Some(structure) = &scene.structure {
        let mut expected = 0usize;
        let mut parts = Vec::new();
        for (i, beam) in structure.beams.iter().enumerate() {
            let length: f64 = (0..D)
                .map(|a| (beam.end[a] - beam.start[a]).powi(2))
                .sum::<f64>()
                .sqrt();
            let mut cells = vec![
                (length / d).round() as usize,
                (beam.height / d).round() as usize,
            ];
            if D == 3 {
                cells.push((beam.width.unwrap_or(d) / d).round() as usize);
            }
            expected += cells.iter().product::<usize>();
            let shape: Vec<String> = cells.iter().map(usize::to_string).collect();
            parts.push(format!("beam {i}: {}", shape.join(" × ")));
        }
        if count != expected {
            return refuse(format!(
                "the structure declares {count} fictitious particles; the scene's beams filled \
                 at spacing d = {d} m hold {expected} ({}): a layer or a row is missing or extra \
                 (PROTOCOL.md §3)",
                parts.join(", ")
            ));
        }
    }
    let fluid = scene
        .fluid()
        .map_err(|e| FluidError::Geometry(e.to_string()))?;
    let origin = &fluid.blocks[0].min;
    let index = |x: &[f64]| -> ([i64; D], f64) {
        let mut worst: f64 = 0.0;
        let cell = std::array::from_fn(|a| {
            let k = (x[a] - origin[a]) / d - 0.5;
            worst = worst.max((k - k.round()).abs());
            k.round() as i64
        });
        (cell, worst)
    };
    let reference = d.powi(D as i32);
    let position = |k: usize| &geometry.positions[k * D..(k + 1) * D];
    for k in 0..count {
        let (_, off) = index(position(k));
        if off > TOLERANCE {
            let off_by = (0..D)
                .map(|a| {
                    let s = (position(k)[a] - origin[a]) / d - 0.5;
                    format!("{:+.3}", s - s.round())
                })
                .collect::<Vec<_>>()
                .join(", ");
            return refuse(format!(
                "fictitious particle {k} at {:?} m is off the fluid's particle lattice by \
                 ({off_by}) spacings: the lattice points are the first water block's min + \
                 (k + ½) d in every axis, d = {d} m (PROTOCOL.md §3)",
                position(k)
            ));
        }
        let volume = geometry.volumes[k];
        if (volume / reference - 1.0).abs() > TOLERANCE {
            return refuse(format!(
                "fictitious particle {k} declares the volume {volume:e}; the undeformed body's \
                 particles have d^{D} = {reference:e} (PROTOCOL.md §3)"
            ));
        }
    }
    if let Some(structure) = &scene.structure {
        // Axis-aligned beams: the section box [start, end] ± half the section.
        let boxes: Vec<Option<([f64; D], [f64; D])>> = structure
            .beams
            .iter()
            .map(|beam| {
                let along: Vec<usize> = (0..D)
                    .filter(|&a| (beam.end[a] - beam.start[a]).abs() > TOLERANCE * d)
                    .collect();
                (along.len() == 1).then(|| {
                    let half = 0.5
                        * beam.height.max(if D == 3 {
                            beam.width.unwrap_or(0.0)
                        } else {
                            0.0
                        });
                    let lo = std::array::from_fn(|a| {
                        beam.start[a].min(beam.end[a]) - if a == along[0] { 0.0 } else { half }
                    });
                    let hi = std::array::from_fn(|a| {
                        beam.start[a].max(beam.end[a]) + if a == along[0] { 0.0 } else { half }
                    });
                    (lo, hi)
                })
            })
            .collect();
        if boxes.iter().all(Option::is_some) {
            for k in 0..count {
                let x = position(k);
                let inside = boxes.iter().flatten().any(|(lo, hi)| {
                    (0..D).all(|a| x[a] >= lo[a] - TOLERANCE * d && x[a] <= hi[a] + TOLERANCE * d)
                });
                if !inside {
                    return refuse(format!(
                        "fictitious particle {k} at {x:?} m lies in no beam of the scene \
                         (PROTOCOL.md §3)"
                    ));
                }
            }
        }
    }
    let occupied: HashSet<[i64; D]> = (0..particles.len())
        .filter(|&i| matches!(particles.kind[i], Kind::Fluid | Kind::Wall))
        .map(|i| index(&particles.x(i)).0)
        .collect();
    let mut seen = HashSet::new();
    for k in 0..count {
        let (cell, _) = index(position(k));
        if occupied.contains(&cell) {
            return refuse(format!(
                "fictitious particle {k} at {:?} m sits on a fluid or wall particle: the body \
                 and the water or walls of the scene overlap",
                position(k)
            ));
        }
        if !seen.insert(cell) {
            return refuse(format!(
                "fictitious particle {k} at {:?} m is declared twice",
                position(k)
            ));
        }
    }
    Ok(())
}
