//! `scenes/elastic-obstacle.toml` through the three real processes at CI size: the dam
//! break onto an elastic obstacle of Walhorn et al. (2005), to t = 0.2 s, at d = 4 mm and
//! Δt = 1e-4 s (three particles across the obstacle; the column is then 37 × 73 particles,
//! 0.148 m instead of 0.146 m wide). The full resolution and the whole history are in
//! docs/hard-cases.md §8b.
//!
//! Checked against the published computations of docs/data/elastic-obstacle-references.csv
//! (Walhorn et al. 2005, Idelsohn et al. 2008, Liu et al. 2013, Meduri et al. 2018,
//! Ryzhakov et al. 2010; digitised from their figures, about ±2 mm): every step converges;
//! the obstacle stays at rest until the front arrives and starts to move when theirs do
//! (0.14–0.17 s); at t = 0.2 s its top is displaced downstream within the range of their
//! values there, widened by the digitisation error: 41.0 mm measured against 30.3–41.7 mm
//! (28.3–43.7 mm with the error; 41.7 mm before the wall rows' density relaxation of
//! fbca752, and 42.4 mm before 9e7fb96, whose first guesses changed the round-off). Before the pressure-peak cap
//! (docs/free-surface-stability.md §2) the run gave 47.2–49.7 mm, and 61.4 mm at
//! Δt = 5e-5 s; with it 46.3 mm at 5e-5 s (docs/hard-cases.md §8b). With the
//! nested-dissection LU, which changes only round-off, 47.0 mm; with the option
//! `fluid.pressure_peak_pairs` (§2 there, "Peaks of two particles") 40.7 mm, and 42.2 mm
//! with that LU.

use fsi_tests::harness::{column, read_csv, real_run, repo_root};
use std::collections::BTreeMap;
use std::time::Duration;

/// The reference curves: source → (time, displacement) points.
fn references() -> BTreeMap<String, Vec<(f64, f64)>> {
    let path = repo_root().join("docs/data/elastic-obstacle-references.csv");
    let text = std::fs::read_to_string(&path).expect("reference data");
    let mut curves: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for line in text.lines().filter(|l| !l.starts_with('#')).skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        let value = |i: usize| fields[i].parse::<f64>().expect("a number");
        curves
            .entry(fields[0].to_string())
            .or_default()
            .push((value(1), value(2)));
    }
    curves
}

fn interpolate(points: &[(f64, f64)], at: f64) -> f64 {
    let k = points
        .windows(2)
        .position(|w| w[0].0 <= at && at <= w[1].0)
        .expect("inside the curve");
    let ((t0, x0), (t1, x1)) = (points[k], points[k + 1]);
    x0 + (x1 - x0) * (at - t0) / (t1 - t0)
}

#[test]
fn the_elastic_obstacle_starts_to_bend_when_the_published_computations_do() {
    let sets: Vec<String> = [
        "scene.spacing=0.004",
        "time.step=1.0e-4",
        "time.end=0.2",
        "output.fields_every=0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let run = real_run(
        "elastic-obstacle",
        &repo_root().join("scenes/elastic-obstacle.toml"),
        &sets,
        Duration::from_secs(900),
    );
    assert!(run.all_succeeded(), "{}", run.logs());
    let rows = run.steps();
    assert!(
        column(&rows, "converged").iter().all(|&c| c == 1.0),
        "not every step converged"
    );
    let probes = read_csv(&run.out.join("probes.csv"));
    let time = column(&probes, "time");
    let x = column(&probes, "tip_x");
    let end = *time.last().expect("probes");
    assert!((end - 0.2).abs() < 1e-9, "the run ended at t = {end}");
    let tip = *x.last().expect("probes");

    let curves = references();
    let at_end: Vec<f64> = curves.values().map(|c| interpolate(c, 0.2)).collect();
    let (low, high) = at_end
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let onset = time
        .iter()
        .zip(&x)
        .find(|&(_, &d)| d > 1e-3)
        .map(|(&t, _)| t)
        .expect("the obstacle moves");
    let resting = time
        .iter()
        .zip(&x)
        .filter(|&(&t, _)| t < 0.12)
        .fold(0.0f64, |m, (_, &d)| m.max(d.abs()));
    println!(
        "elastic obstacle, d = 4 mm: at rest to 0.12 s within {resting:.1e} m, top 1 mm \
         downstream at t = {onset:.4} s, {:.2} mm at 0.2 s (published {:.1}–{:.1} mm), \
         {:.2} iterations per step",
        tip * 1e3,
        low * 1e3,
        high * 1e3,
        column(&rows, "iterations").iter().sum::<f64>() / rows.len() as f64
    );
    assert!(
        resting < 1e-4,
        "the obstacle moved by {resting:e} m before the front came"
    );
    assert!(
        (0.14..=0.17).contains(&onset),
        "the obstacle starts to bend at t = {onset}"
    );
    let slack = 2e-3;
    assert!(
        (low - slack..=high + slack).contains(&tip),
        "top displaced by {tip:e} m at 0.2 s, published {low:e} … {high:e} m"
    );
}
