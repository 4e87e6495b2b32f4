//! Colours and marks shared by the views.

use crate::pipeline::motion::MotionState;
use crate::review::decision::Verdict;
use egui::Color32;

/// The colour of a motion state.
pub fn state_colour(s: MotionState) -> Color32 {
    match s {
        MotionState::Static => Color32::from_rgb(77, 163, 255),
        MotionState::Moving => Color32::from_rgb(255, 150, 50),
        MotionState::Undecided => Color32::from_rgb(175, 175, 175),
    }
}

/// Ground truth.
pub const GT_COLOUR: Color32 = Color32::from_rgb(90, 220, 120);
/// The selection outline.
pub const SELECTED_COLOUR: Color32 = Color32::WHITE;

/// A short mark for a verdict.
pub fn verdict_mark(v: Verdict) -> &'static str {
    match v {
        Verdict::Pending => "",
        Verdict::Accepted => " [A]",
        Verdict::Rejected => " [R]",
    }
}

/// A word for a state.
pub fn state_word(s: MotionState) -> &'static str {
    match s {
        MotionState::Static => "static",
        MotionState::Moving => "moving",
        MotionState::Undecided => "undecided",
    }
}
