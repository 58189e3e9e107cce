//! Lab: fill of the PPE factors (faer LU with COLAMD vs Cholesky structure of A + Aᵀ).
use faer::Side;
use faer::sparse::SymbolicSparseColMat;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymmetricOrdering, factorize_symbolic_cholesky,
};
use fluid_solver::setup;
use protocol::StepInfo;
use protocol::scene::Scene;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let spacing: f64 = args.get(1).map_or(Ok(0.01), |s| s.parse())?;
    let dt = 5.0e-4 * spacing / 0.01;
    let overrides = vec![
        format!("scene.spacing={spacing}"),
        format!("time.step={dt}"),
    ];
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    let scene = Scene::load(&path, &overrides)?;
    let mut solver = setup::solver::<2>(&scene, None)?;
    let count = solver.particles.fictitious_count();
    let mut forces = vec![0.0; 2 * count];
    let v = vec![0.0; 2 * count];
    let info = StepInfo {
        step: 1,
        iteration: 0,
        time: dt,
        dt,
    };
    solver.iterate(&info, &v, &mut forces)?;
    let a = solver.pressure_matrix().expect("matrix").clone();
    let n = a.size();
    // Upper triangle of the pattern of A + Aᵀ, CSC.
    let mut cols: Vec<Vec<usize>> = vec![Vec::new(); n];
    for i in 0..n {
        for k in a.row_offsets[i]..a.row_offsets[i + 1] {
            let j = a.columns[k];
            let (r, c) = if i <= j { (i, j) } else { (j, i) };
            cols[c].push(r);
        }
    }
    let mut ptr = vec![0usize];
    let mut idx = Vec::new();
    for c in cols.iter_mut() {
        c.sort_unstable();
        c.dedup();
        idx.extend_from_slice(c);
        ptr.push(idx.len());
    }
    let sym = SymbolicSparseColMat::new_checked(n, n, ptr, None, idx);
    let chol = factorize_symbolic_cholesky(
        sym.as_ref(),
        Side::Upper,
        SymmetricOrdering::Amd,
        CholeskySymbolicParams::default(),
    )?;
    println!(
        "n = {n}, nnz(A) = {}, nnz(L) AMD on A+Aᵀ = {}",
        a.values.len(),
        chol.len_val()
    );
    Ok(())
}
