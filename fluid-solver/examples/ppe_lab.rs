//! Lab: how well does the sparse LU of an old step's PPE matrix precondition a later one,
//! what do its triangular solves cost (partial pivoting, and static pivoting on the
//! structure of A + Aᵀ), and how much fill does a symmetric ordering have?
//!
//! `cargo run -p fluid-solver --release --example ppe_lab -- [SPACING] [STEPS]`

use faer::Side;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use fluid_solver::pressure::{SparseMatrix, SymmetricLu, symmetric_pattern};
use fluid_solver::setup;
use protocol::scene::Scene;
use std::path::Path;
use std::time::Instant;

fn lu_of(m: &SparseMatrix) -> faer::sparse::linalg::solvers::Lu<usize, f64> {
    let n = m.size();
    let symbolic = SymbolicSparseColMat::new_checked(
        n,
        n,
        m.row_offsets.clone(),
        None,
        m.columns.iter().map(|&c| c as usize).collect(),
    );
    SparseColMat::new(symbolic, m.values.clone())
        .sp_lu()
        .expect("lu")
}

fn lu32_of(m: &SparseMatrix) -> faer::sparse::linalg::solvers::Lu<u32, f32> {
    let n = m.size();
    let symbolic = SymbolicSparseColMat::new_checked(
        n,
        n,
        m.row_offsets.iter().map(|&v| v as u32).collect(),
        None,
        m.columns.clone(),
    );
    SparseColMat::new(symbolic, m.values.iter().map(|&v| v as f32).collect())
        .sp_lu()
        .expect("lu")
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    fluid_solver::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let spacing: f64 = args.get(1).map_or(Ok(0.01), |s| s.parse())?;
    let steps: u64 = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let dt = 5.0e-4 * spacing / 0.01;
    let overrides = vec![
        format!("scene.spacing={spacing}"),
        format!("time.step={dt}"),
    ];
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    let scene = Scene::load(&path, &overrides)?;
    let mut solver = setup::solver::<2>(&scene, None)?;
    let matrices = solver.pressure_matrices_with_oscillating_bodies(dt, steps)?;
    let a0 = &matrices[0];
    let n = a0.size();
    println!("n = {n}, nnz = {}", a0.values.len());
    let sym = symmetric_pattern(a0, &a0.transpose());
    let chol = factorize_symbolic_cholesky(
        sym.as_ref(),
        Side::Upper,
        SymmetricOrdering::Amd,
        CholeskySymbolicParams::default(),
    )?;
    println!(
        "symmetric ordering: nnz(L) of the Cholesky structure of A + Aᵀ with AMD = {} ({:.1} × nnz(A))",
        chol.len_val(),
        chol.len_val() as f64 / a0.values.len() as f64
    );

    let t = Instant::now();
    let lu = lu_of(a0);
    println!("sp_lu: {:.1} ms", 1e3 * t.elapsed().as_secs_f64());
    let mut x = vec![1.0; n];
    let t = Instant::now();
    for _ in 0..10 {
        lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(&mut x, n, 1));
    }
    println!("LU solve: {:.2} ms", 1e2 * t.elapsed().as_secs_f64());
    let mut y = vec![0.0; n];
    let t = Instant::now();
    for _ in 0..100 {
        a0.multiply(&x, &mut y);
    }
    println!("matvec: {:.3} ms", 10.0 * t.elapsed().as_secs_f64());
    let t = Instant::now();
    let lu32 = lu32_of(a0);
    println!("sp_lu f32/u32: {:.1} ms", 1e3 * t.elapsed().as_secs_f64());
    let mut x32 = vec![1.0f32; n];
    let t = Instant::now();
    for _ in 0..10 {
        lu32.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(&mut x32, n, 1));
    }
    println!("LU f32 solve: {:.2} ms", 1e2 * t.elapsed().as_secs_f64());
    for round in 0..3 {
        let t = Instant::now();
        let again = SymmetricLu::<f32>::new(a0)?;
        println!(
            "static-pivoting LU f32, round {round}: {:.1} ms",
            1e3 * t.elapsed().as_secs_f64()
        );
        drop(again);
    }
    let t = Instant::now();
    let symmetric = SymmetricLu::<f32>::new(a0)?;
    println!(
        "static-pivoting LU f32: {:.1} ms, {} entries stored, {} pivots replaced",
        1e3 * t.elapsed().as_secs_f64(),
        symmetric.stored(),
        symmetric.perturbed
    );
    let (largest, serial) = symmetric.split();
    println!("two threads: larger part {largest:.3}, serial rest {serial:.3} of the entries");
    let mut z = vec![1.0; n];
    let t = Instant::now();
    for _ in 0..50 {
        symmetric.apply(&mut z);
    }
    println!(
        "static-pivoting LU f32 solve: {:.2} ms",
        20.0 * t.elapsed().as_secs_f64()
    );
    let apply32 = |z: &mut Vec<f64>| {
        let mut w: Vec<f32> = z.iter().map(|&v| v as f32).collect();
        lu32.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(&mut w, n, 1));
        z.iter_mut().zip(&w).for_each(|(z, w)| *z = f64::from(*w));
    };
    // Richardson with the lagged LU: contraction factor per sweep.
    let p: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64 * 0.37).sin()).collect();
    for variant in ["partial f64", "partial f32", "static f32"] {
        println!("LU: {variant}");
        for (k, a) in matrices.iter().enumerate().skip(1).step_by(4) {
            let same = a.columns == a0.columns;
            let mut b = vec![0.0; n];
            a.multiply(&p, &mut b);
            let bn = norm(&b);
            let mut x = vec![0.0; n];
            let mut r = b.clone();
            let mut rates = Vec::new();
            let mut last = 1.0;
            for _ in 0..6 {
                let mut z = r.clone();
                if variant == "static f32" {
                    symmetric.apply(&mut z);
                } else if variant == "partial f32" {
                    apply32(&mut z);
                } else {
                    lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(
                        &mut z, n, 1,
                    ));
                }
                x.iter_mut().zip(&z).for_each(|(x, z)| *x += z);
                a.multiply(&x, &mut r);
                r.iter_mut().zip(&b).for_each(|(r, b)| *r = b - *r);
                let res = norm(&r) / bn;
                rates.push(res / last);
                last = res;
            }
            println!(
                "step {}: same pattern {same}, Richardson residual {last:.2e}, rates {:?}",
                k + 1,
                rates.iter().map(|r| format!("{r:.1e}")).collect::<Vec<_>>()
            );
        }
    }
    Ok(())
}
