//! The `[fluid]` section.

use super::{Check, SceneError, SceneInfo};
use serde::Deserialize;

/// The `[fluid]` section. (Placeholder: extended by the fluid solver's work.)
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fluid {}

impl Fluid {
    pub(crate) fn validate(&self, _check: &Check, _scene: &SceneInfo) -> Result<(), SceneError> {
        Ok(())
    }
}
