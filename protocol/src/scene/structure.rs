//! The `[structure]` section.

use super::{Check, SceneError, SceneInfo};
use serde::Deserialize;

/// The `[structure]` section. (Placeholder: extended by the structure solver's work.)
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Structure {}

impl Structure {
    pub(crate) fn validate(&self, _check: &Check, _scene: &SceneInfo) -> Result<(), SceneError> {
        Ok(())
    }
}
