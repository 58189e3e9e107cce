//! Output files: particle fields as VTU every N steps with a `fluid.pvd` time file for
//! ParaView, the stage timing as `fluid-timing.json`, and `fluid-probes.csv` (every
//! `output.probes_every` steps).

use crate::error::FluidError;
use crate::particles::{Kind, Particles};
use crate::solver::FluidSolver;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Writes the output directory of one fluid run.
#[derive(Debug)]
pub struct OutputWriter {
    directory: PathBuf,
    fields_every: u64,
    /// (time, relative file name) of every VTU written.
    frames: Vec<(f64, String)>,
    probes: Option<csv::Writer<std::fs::File>>,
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

    /// (time, file) of the field frames written so far, as `fluid.pvd` lists them.
    pub fn frames(&self) -> &[(f64, String)] {
        &self.frames
    }

    /// Continues the frame list of a run resumed from a checkpoint.
    pub fn restore_frames(&mut self, frames: Vec<(f64, String)>) {
        self.frames = frames;
    }

    /// Continues `fluid-probes.csv` of a run resumed from a checkpoint at `time`: the rows
    /// up to `time` are kept, the later ones (written by the run after its checkpoint) are
    /// dropped, and new rows are appended. `volume_error` is measured against the density
    /// at the restart.
    pub fn resume_probes(&mut self, time: f64) -> Result<(), FluidError> {
        let path = self.directory.join("fluid-probes.csv");
        let Ok(text) = std::fs::read_to_string(&path) else {
            return Ok(());
        };
        let kept: String = text
            .lines()
            .enumerate()
            .filter(|(n, line)| {
                *n == 0
                    || line
                        .split(',')
                        .next()
                        .and_then(|t| t.parse::<f64>().ok())
                        .is_some_and(|t| t <= time * (1.0 + 1e-12))
            })
            .map(|(_, line)| format!("{line}\n"))
            .collect();
        std::fs::write(&path, &kept).map_err(io(&path))?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(io(&path))?;
        self.probes = Some(csv::Writer::from_writer(file));
        Ok(())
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
        let csv_error = |e: csv::Error| io(&path)(e.into());
        if self.probes.is_none() {
            let file = std::fs::File::create(&path).map_err(io(&path))?;
            let mut writer = csv::Writer::from_writer(file);
            writer.write_record(&measures.names).map_err(csv_error)?;
            self.probes = Some(writer);
        }
        let writer = self.probes.as_mut().expect("opened above");
        writer
            .write_record(measures.values.iter().map(|v| format!("{v:.9e}")))
            .map_err(csv_error)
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

/// A binary VTU (VTK XML unstructured grid of vertices, format 1.0, little-endian, data
/// appended raw with UInt64 block headers) with pressure, velocity, kind (0 fluid, 1 wall,
/// 2 fictitious), volume and the free-surface flag of the last accepted step (1 on
/// free-surface fluid particles). Values are written bit for bit (positions and vectors
/// embedded in 3D); ParaView, VisIt, meshio and the `vtk` package read it.
pub fn vtu<const D: usize>(particles: &Particles<D>, free_surface: &[bool]) -> Vec<u8> {
    let n = particles.len();
    let embed = |v: [f64; D]| [v[0], v[1], if D == 3 { v[D - 1] } else { 0.0 }];
    let mut blocks: Vec<(&str, &str, usize, Vec<u8>)> = Vec::new();
    let f64s = |values: &mut dyn Iterator<Item = f64>| -> Vec<u8> {
        values.flat_map(f64::to_le_bytes).collect()
    };
    let points = f64s(&mut (0..n).flat_map(|i| embed(particles.x(i))));
    let connectivity: Vec<u8> = (0..n as i64).flat_map(i64::to_le_bytes).collect();
    let offsets: Vec<u8> = (1..=n as i64).flat_map(i64::to_le_bytes).collect();
    let types = vec![1u8; n]; // VTK_VERTEX
    let pressure = f64s(&mut particles.pressure.iter().copied());
    let velocity = f64s(&mut (0..n).flat_map(|i| embed(particles.u(i))));
    let kind: Vec<u8> = particles
        .kind
        .iter()
        .map(|k| match k {
            Kind::Fluid => 0i32,
            Kind::Wall => 1,
            Kind::Fictitious => 2,
        })
        .flat_map(i32::to_le_bytes)
        .collect();
    let volume = f64s(&mut particles.volume.iter().copied());
    let flags: Vec<u8> = (0..n)
        .map(|i| u8::from(free_surface.get(i).copied().unwrap_or(false)))
        .collect();
    blocks.push(("Float64", "NumberOfComponents=\"3\"", 0, points));
    blocks.push(("Int64", "Name=\"connectivity\"", 1, connectivity));
    blocks.push(("Int64", "Name=\"offsets\"", 1, offsets));
    blocks.push(("UInt8", "Name=\"types\"", 1, types));
    blocks.push(("Float64", "Name=\"pressure\"", 2, pressure));
    blocks.push((
        "Float64",
        "Name=\"velocity\" NumberOfComponents=\"3\"",
        2,
        velocity,
    ));
    blocks.push(("Int32", "Name=\"kind\"", 2, kind));
    blocks.push(("Float64", "Name=\"volume\"", 2, volume));
    blocks.push(("UInt8", "Name=\"free_surface\"", 2, flags));
    let mut xml = String::new();
    let _ = write!(
        xml,
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" \
         byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<UnstructuredGrid>\n\
         <Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{n}\">\n"
    );
    let sections = [
        ("<Points>\n", "</Points>\n"),
        ("<Cells>\n", "</Cells>\n"),
        (
            "<PointData Scalars=\"pressure\" Vectors=\"velocity\">\n",
            "</PointData>\n",
        ),
    ];
    let mut offset = 0usize;
    for (section, (open, close)) in sections.iter().enumerate() {
        xml.push_str(open);
        for (kind, attributes, _, data) in blocks.iter().filter(|b| b.2 == section) {
            let _ = writeln!(
                xml,
                "<DataArray type=\"{kind}\" {attributes} format=\"appended\" offset=\"{offset}\"/>"
            );
            offset += 8 + data.len();
        }
        xml.push_str(close);
    }
    xml.push_str("</Piece>\n</UnstructuredGrid>\n<AppendedData encoding=\"raw\">\n_");
    let mut bytes = xml.into_bytes();
    bytes.reserve(offset + 64);
    for (_, _, _, data) in &blocks {
        bytes.extend_from_slice(&(data.len() as u64).to_le_bytes());
        bytes.extend_from_slice(data);
    }
    bytes.extend_from_slice(b"\n</AppendedData>\n</VTKFile>\n");
    bytes
}
