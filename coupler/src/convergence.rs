//! Convergence measures on the residual r = ũ − u of the fictitious-particle velocities.

use crate::vector::dot;
use protocol::scene::coupling::{Convergence as ConvergenceConfig, Require};

/// Euclidean norm.
pub fn norm(values: &[f64]) -> f64 {
    dot(values, values).sqrt()
}

/// Root mean square over all components.
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        norm(values) / (values.len() as f64).sqrt()
    }
}

/// One convergence criterion.
pub trait Measure: Send {
    /// Called before the first iteration of every time step.
    fn start_step(&mut self);
    /// Whether the residual of this iteration meets the criterion.
    fn met(&mut self, residual: &[f64]) -> bool;
    fn describe(&self) -> String;
}

/// ‖r^l‖ / ‖r^1‖ < limit (the paper's test, ε = 1e-3). A zero first residual counts as met.
#[derive(Debug, Clone)]
pub struct Relative {
    pub limit: f64,
    first: Option<f64>,
}

impl Relative {
    pub fn new(limit: f64) -> Self {
        Self { limit, first: None }
    }
}

impl Measure for Relative {
    fn start_step(&mut self) {
        self.first = None;
    }
    fn met(&mut self, residual: &[f64]) -> bool {
        let n = norm(residual);
        let first = *self.first.get_or_insert(n);
        if first == 0.0 {
            true
        } else {
            n / first < self.limit
        }
    }
    fn describe(&self) -> String {
        format!("relative < {:e}", self.limit)
    }
}

/// RMS(r) < limit (m/s).
#[derive(Debug, Clone)]
pub struct Absolute {
    pub limit: f64,
}

impl Measure for Absolute {
    fn start_step(&mut self) {}
    fn met(&mut self, residual: &[f64]) -> bool {
        rms(residual) < self.limit
    }
    fn describe(&self) -> String {
        format!("rms < {:e} m/s", self.limit)
    }
}

/// Several measures combined with `any` or `all`.
pub struct Combined {
    measures: Vec<Box<dyn Measure>>,
    require: Require,
}

impl std::fmt::Debug for Combined {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl Combined {
    pub fn new(measures: Vec<Box<dyn Measure>>, require: Require) -> Self {
        Self { measures, require }
    }
}

impl Measure for Combined {
    fn start_step(&mut self) {
        self.measures.iter_mut().for_each(|m| m.start_step());
    }
    fn met(&mut self, residual: &[f64]) -> bool {
        // Every measure sees every residual (the relative one records the first).
        let results: Vec<bool> = self.measures.iter_mut().map(|m| m.met(residual)).collect();
        match self.require {
            Require::Any => results.iter().any(|x| *x),
            Require::All => results.iter().all(|x| *x),
        }
    }
    fn describe(&self) -> String {
        let join = match self.require {
            Require::Any => " or ",
            Require::All => " and ",
        };
        self.measures
            .iter()
            .map(|m| m.describe())
            .collect::<Vec<_>>()
            .join(join)
    }
}

/// Builds the test a scene asks for.
pub fn build(config: &ConvergenceConfig) -> Box<dyn Measure> {
    let mut measures: Vec<Box<dyn Measure>> = Vec::new();
    if let Some(limit) = config.relative {
        measures.push(Box::new(Relative::new(limit)));
    }
    if let Some(limit) = config.absolute {
        measures.push(Box::new(Absolute { limit }));
    }
    Box::new(Combined::new(measures, config.require))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_is_measured_against_the_first_residual_of_the_step() {
        let mut m = Relative::new(1e-3);
        assert!(!m.met(&[3.0, 4.0])); // ‖r¹‖ = 5
        assert!(!m.met(&[0.005, 0.0])); // 1e-3, not below
        assert!(m.met(&[0.0049, 0.0]));
        m.start_step();
        assert!(!m.met(&[0.0049, 0.0])); // new first residual
    }

    #[test]
    fn a_zero_first_residual_is_converged() {
        assert!(Relative::new(1e-3).met(&[0.0, 0.0]));
    }

    #[test]
    fn absolute_uses_the_rms_over_components() {
        let mut m = Absolute { limit: 1.0 };
        assert!(!m.met(&[1.0, 1.0, 1.0, 1.0]));
        assert!(m.met(&[1.9, 0.0, 0.0, 0.0])); // rms 0.95
    }

    #[test]
    fn combinations_follow_any_and_all() {
        let make = |require| {
            Combined::new(
                vec![
                    Box::new(Relative::new(0.5)),
                    Box::new(Absolute { limit: 10.0 }),
                ],
                require,
            )
        };
        let mut any = make(Require::Any);
        assert!(any.met(&[4.0])); // absolute met, relative (1.0) not
        let mut all = make(Require::All);
        assert!(!all.met(&[4.0]));
        assert!(all.met(&[1.0]));
    }
}
