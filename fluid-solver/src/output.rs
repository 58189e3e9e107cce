//! Output files: particle fields as VTU every N steps with a `fluid.pvd` time file for
//! ParaView, the stage timing as `fluid-timing.json`, and (standalone) `fluid-probes.csv`.

use crate::error::FluidError;
use crate::particles::{Kind, Particles};
use crate::solver::FluidSolver;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Writes the output directory of one fluid run.
#[derive(Debug)]
pub struct OutputWriter {
    directory: PathBuf,
    fields_every: u64,
    /// (time, relative file name) of every VTU written.
    frames: Vec<(f64, String)>,
    probes: Option<std::io::BufWriter<std::fs::File>>,
    measures: crate::probes::Probes,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FluidError + '_ {
    move |source| FluidError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl OutputWriter {
    /// Creates `directory` (and `fields/` when fields are written); `probes` are the
    /// scene's extra columns of `fluid-probes.csv`.
    pub fn new(
        directory: &Path,
        fields_every: u64,
        probes: Vec<protocol::scene::fluid::FluidProbe>,
    ) -> Result<Self, FluidError> {
        std::fs::create_dir_all(directory).map_err(io(directory))?;
        if fields_every > 0 {
            let fields = directory.join("fields");
            std::fs::create_dir_all(&fields).map_err(io(&fields))?;
        }
        Ok(Self {
            directory: directory.to_path_buf(),
            fields_every,
            frames: Vec::new(),
            probes: None,
            measures: crate::probes::Probes::new(probes),
        })
    }

    /// Writes the fields if `step` is a multiple of the cadence (step 0 included).
    pub fn maybe_write_fields<const D: usize>(
        &mut self,
        solver: &FluidSolver<D>,
    ) -> Result<(), FluidError> {
        if self.fields_every == 0 || !solver.step.is_multiple_of(self.fields_every) {
            return Ok(());
        }
        let name = format!("fields/fluid_{:06}.vtu", solver.step);
        let path = self.directory.join(&name);
        std::fs::write(&path, vtu(&solver.particles, &solver.free_surface)).map_err(io(&path))?;
        self.frames.push((solver.time, name));
        self.write_pvd()
    }

    fn write_pvd(&self) -> Result<(), FluidError> {
        let mut text = String::from(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n  <Collection>\n",
        );
        for (time, name) in &self.frames {
            let _ = writeln!(
                text,
                "    <DataSet timestep=\"{time:.9e}\" part=\"0\" file=\"{name}\"/>"
            );
        }
        text.push_str("  </Collection>\n</VTKFile>\n");
        let path = self.directory.join("fluid.pvd");
        std::fs::write(&path, text).map_err(io(&path))
    }

    /// Writes `fluid-timing.json`: the stages that ran (the scene's effects), phase totals,
    /// means per step and per-step records.
    pub fn write_timing<const D: usize>(&self, solver: &FluidSolver<D>) -> Result<(), FluidError> {
        let timing = &solver.timing;
        let later: Vec<f64> = timing
            .steps
            .iter()
            .filter(|s| s.iterations > 1)
            .map(|s| s.later_iterations / f64::from(s.iterations - 1))
            .collect();
        let summary = serde_json::json!({
            "particles": {
                "fluid": solver.particles.fluid_count,
                "wall": solver.particles.wall_count,
                "fictitious": solver.particles.fictitious_count(),
            },
            "stages": solver.stages.names(),
            "steps": timing.steps.len(),
            "totals_seconds": timing.totals,
            "mean_per_step_seconds": timing.mean(1),
            "mean_first_iteration_seconds": mean(timing.steps.iter().skip(1).map(|s| s.first_iteration)),
            "mean_later_iteration_seconds": mean(later.iter().copied()),
            "per_step": timing.steps,
        });
        let path = self.directory.join("fluid-timing.json");
        let text = serde_json::to_string_pretty(&summary).expect("timing serialises");
        std::fs::write(&path, text).map_err(io(&path))
    }

    /// Appends a line to `fluid-probes.csv` (columns: `probes.rs`).
    pub fn write_probes<const D: usize>(
        &mut self,
        solver: &FluidSolver<D>,
    ) -> Result<(), FluidError> {
        let path = self.directory.join("fluid-probes.csv");
        let measures = self.measures.measure(solver);
        if self.probes.is_none() {
            let file = std::fs::File::create(&path).map_err(io(&path))?;
            let mut writer = std::io::BufWriter::new(file);
            writeln!(writer, "{}", measures.names.join(",")).map_err(io(&path))?;
            self.probes = Some(writer);
        }
        let values: Vec<String> = measures.values.iter().map(|v| format!("{v:.9e}")).collect();
        let writer = self.probes.as_mut().expect("opened above");
        writeln!(writer, "{}", values.join(",")).map_err(io(&path))
    }

    /// Flushes the probe file.
    pub fn flush(&mut self) -> Result<(), FluidError> {
        let path = self.directory.join("fluid-probes.csv");
        if let Some(w) = self.probes.as_mut() {
            w.flush().map_err(io(&path))?;
        }
        Ok(())
    }
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// An ASCII VTU (unstructured grid of vertices) with pressure, velocity, kind, volume and
/// the free-surface flag of the last accepted step (1 on free-surface fluid particles).
pub fn vtu<const D: usize>(particles: &Particles<D>, free_surface: &[bool]) -> String {
    let n = particles.len();
    let mut s = String::with_capacity(n * 120);
    let _ = write!(
        s,
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n\
         <UnstructuredGrid>\n<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{n}\">\n<Points>\n\
         <DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n"
    );
    let triple = |s: &mut String, v: [f64; D]| {
        let z = if D == 3 { v[D - 1] } else { 0.0 };
        let _ = writeln!(s, "{:.9e} {:.9e} {:.9e}", v[0], v[1], z);
    };
    for i in 0..n {
        triple(&mut s, particles.x(i));
    }
    s.push_str("</DataArray>\n</Points>\n<Cells>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for i in 0..n {
        let _ = writeln!(s, "{i}");
    }
    s.push_str("</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for i in 0..n {
        let _ = writeln!(s, "{}", i + 1);
    }
    s.push_str("</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n");
    for _ in 0..n {
        s.push_str("1\n");
    }
    s.push_str("</DataArray>\n</Cells>\n<PointData Scalars=\"pressure\" Vectors=\"velocity\">\n");
    s.push_str("<DataArray type=\"Float64\" Name=\"pressure\" format=\"ascii\">\n");
    for &p in &particles.pressure {
        let _ = writeln!(s, "{p:.9e}");
    }
    s.push_str("</DataArray>\n<DataArray type=\"Float64\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for i in 0..n {
        triple(&mut s, particles.u(i));
    }
    s.push_str("</DataArray>\n<DataArray type=\"Int32\" Name=\"kind\" format=\"ascii\">\n");
    for k in &particles.kind {
        let code = match k {
            Kind::Fluid => 0,
            Kind::Wall => 1,
            Kind::Fictitious => 2,
        };
        let _ = writeln!(s, "{code}");
    }
    s.push_str("</DataArray>\n<DataArray type=\"Float64\" Name=\"volume\" format=\"ascii\">\n");
    for v in &particles.volume {
        let _ = writeln!(s, "{v:.9e}");
    }
    s.push_str("</DataArray>\n<DataArray type=\"UInt8\" Name=\"free_surface\" format=\"ascii\">\n");
    for i in 0..n {
        s.push_str(if free_surface.get(i).copied().unwrap_or(false) {
            "1\n"
        } else {
            "0\n"
        });
    }
    s.push_str("</DataArray>\n</PointData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
    s
}
