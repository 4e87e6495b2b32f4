//! The review workflow, independent of any UI: decisions with undo, sessions that never lose
//! work, the review queue, what the views draw of a track, and the export.

pub mod decision;
pub mod export;
pub mod profile;
pub mod queue;
pub mod session;
pub mod source;

pub use decision::{Action, Decisions, TrackDecision, Verdict};
pub use session::{Opened, Session, SessionKey};
