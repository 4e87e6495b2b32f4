//! The motion state of a car: the domain type the refinement decides, the evaluation
//! judges and the review shows. It lives below all three.

use serde::{Deserialize, Serialize};

/// A motion state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionState {
    /// Parked or standing.
    Static,
    /// Driving.
    Moving,
    /// Not decided (too short, or the evidence is unclear).
    Undecided,
}
